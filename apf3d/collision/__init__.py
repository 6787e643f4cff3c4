"""The two collision paths: :mod:`~apf3d.collision.distance`, the planner's fast nearest points
(convex hulls, compiled broad phase and GJK), and :mod:`~apf3d.collision.validate`, the judge
(exact meshes through coal, shares nothing with the planner's distance code)."""
