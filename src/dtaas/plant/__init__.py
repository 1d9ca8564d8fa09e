"""The built-in truth model of the platform (docs/model.md)."""
