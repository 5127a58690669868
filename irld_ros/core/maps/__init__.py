"""Map formats and loading: every way a :class:`~irld_ros.core.gridworld.TileMap` is made.

- :mod:`.checks`: the checks every map passes and :func:`~.checks.build_map`, the checked constructor;
- :mod:`.grid_yaml`: the YAML grid format (:func:`~.grid_yaml.parse_map`, :func:`~.grid_yaml.save_map`);
- :mod:`.nav2`: nav2 ``map_server`` map files; :mod:`.building`: a nav2 map with region
  layers, coarsened to person-scale cells;
- :mod:`.load`: :func:`~.load.load_map`, a map file of any of these formats;
- :mod:`.thesis`: the thesis's maps (designed, unreachable, random clustered).
"""
