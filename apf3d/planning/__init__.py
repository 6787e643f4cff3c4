"""Planners: the potential fields, the APF descent and its escapes, RRTConnect, the hybrid, the
reactive controller, and VAMP (optional) as a baseline and as an exact planner's front end."""
