"""Geometry that knows no robot and no scene: coal shapes, mesh files and convex hulls,
kinematics of joint chains, the compiled GJK, point-cloud queries."""
