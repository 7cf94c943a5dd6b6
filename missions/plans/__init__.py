"""Plan files: the one plan model, assembling a path into a plan, checks, metrics, exports and previews."""
