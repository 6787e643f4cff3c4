"""Planners: the potential fields, the APF descent and its escapes, RRTConnect, the hybrid and the
reactive controller."""
