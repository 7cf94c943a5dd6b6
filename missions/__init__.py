"""Riverine missions: river maps, coverage planners, metrics, plan files, post-survey products."""
