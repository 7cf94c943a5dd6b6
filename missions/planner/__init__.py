"""Coverage planners: L-Cover, T-Cover, Z-Cover (equal triangles and fixed angle).

One pipeline (:func:`missions.planner.pipeline.plan_path`): a :class:`ReachFrame`
of cross-sections along the reach, a pattern strategy that proposes runs of
waypoints, and a legaliser that routes every leg through the water minus the
margin. Strategies are small classes with a separate objective.
"""
