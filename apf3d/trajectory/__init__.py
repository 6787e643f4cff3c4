"""From a path to a trajectory: shortcutting, corner smoothing, time parameterization, export."""
