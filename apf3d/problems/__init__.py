"""Problems: the :class:`Scene`, :class:`Goal` and :class:`Obstacle` values, TOML scene and
problem-set/1 loading with their checks, and the MotionBenchMaker import."""
