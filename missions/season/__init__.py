"""A season of surveys: runs ingested into a Parquet dataset, gridded in tiles on Dask.

``riverine survey ingest`` (:mod:`missions.season.dataset`) and ``survey map|coverage|fill
--dataset`` (:mod:`missions.season.tiles`, :mod:`missions.season.cli`); docs/survey.md,
"A season of surveys". The office's extra ``riverine[season]`` (dask[distributed],
pyarrow): both are imported inside the functions that use them, never at module level,
so nothing on the daemon's or the plain ``survey`` commands' path loads them.
"""
