"""Map sources beyond the core's own YAML grid: nav2 ``map_server`` map files (:mod:`.nav2`)."""
