"""Robot models: :class:`Robot` (immutable once built) from example-robot-data, a URDF or
pinocchio models, and the paper's planar arm."""
