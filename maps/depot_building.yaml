# The nav2 depot (nav2_bringup maps, Apache-2.0; see maps/README.md) as a building for a person
# (format: docs/maps.md): the speed-filter mask's two zones as "slow" (passable, slippery) and
# the keepout mask's zones as "stairs" (impassable for this person, who avoids them). The
# starts lie between the three stair bands, level with the goal, so that crossing a band
# would be the person's shortest way: their detours are what identify the stairs.
name: depot
map: depot.yaml
cell_size: 0.5
regions:
  - image: depot_speed.pgm
    legend: {0: ~, 127: slow, 191: slow, 205: ~, 254: ~}
  - image: depot_keepout.pgm
    legend: {0: stairs, 205: ~, 254: ~}
goals:
  - {position: [29.0, 10.5], reward: 10}
starts: [[18.8, 9.0], [18.8, 10.0], [18.8, 10.5], [18.8, 11.5], [22.8, 9.0], [22.8, 10.0], [22.8, 10.5], [22.8, 11.5]]
dynamics:
  floor: {slip: 0.1}
  slow: {slip: 0.6}
  stairs: stuck
avoid: [stairs]
