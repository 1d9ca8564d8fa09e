"""The built-in truth model of the platform (model.md sec. 2)."""
