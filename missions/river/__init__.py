"""River maps: water polygons and occupancy grids, their geometry and projections."""
