"""Plant identification from rig logs: the experiment plan, the fit and the replay
(docs/identification.md)."""
