zenav_map: 1
name: rooms
# Harder test map: a 10 x 10 m floor of six rooms joined by doorways 0.9-1.2 m wide, so a reactive
# policy has to find a door (often two or three in a row) to reach most goals. Rooms: A (x 0-3,
# y 0-3, the start), B (x 3-10, y 0-3), C (x 0-5, y 3-6.8), D (x 0-5, y 6.8-10), E (x 5-10,
# y 3-6.8), F (x 5-10, y 6.8-10). Doors: A-B 1.0 m, A-C 0.9 m, B-E 1.1 m, C-D 1.2 m, D-F 1.0 m,
# E-F 1.0 m; C and E share no door, so the rooms form one loop A-B-E-F-D-C-A. A little furniture
# in every room (a table, a cabinet, a bed, a shelf, two stools, a bin).
bounds: [0, 0, 10, 10]
walls:
  - [3.0, 0.0, 3.0, 1.6]    # A | B, door y 1.6-2.6
  - [3.0, 2.6, 3.0, 3.0]
  - [0.0, 3.0, 1.8, 3.0]    # A / C, door x 1.8-2.7
  - [2.7, 3.0, 8.3, 3.0]    # B / C, E; door B-E x 8.3-9.4
  - [9.4, 3.0, 10.0, 3.0]
  - [5.0, 3.0, 5.0, 8.6]    # C, D | E, F; door D-F y 8.6-9.6
  - [5.0, 9.6, 5.0, 10.0]
  - [0.0, 6.8, 3.4, 6.8]    # C / D, door x 3.4-4.6
  - [4.6, 6.8, 5.0, 6.8]
  - [5.0, 6.8, 5.6, 6.8]    # E / F, door x 5.6-6.6
  - [6.6, 6.8, 10.0, 6.8]
rectangles:
  - {center: [6.5, 1.5], size: [1.2, 0.7], angle: 0}    # B: table
  - {center: [2.2, 8.5], size: [0.8, 0.5], angle: 20}   # D: cabinet
  - {center: [8.0, 8.5], size: [0.6, 1.0], angle: 0}    # F: shelf
circles:
  - {center: [2.2, 0.6], radius: 0.25}   # A: bin
  - {center: [2.5, 5.0], radius: 0.35}   # C: stool
  - {center: [7.5, 5.0], radius: 0.3}    # E: stool
# Evaluation protocol (§5.2): one start, 64 goals sampled with seed 8 by
# common.maps.sample_eval_protocol with the EnvConfig clearances (start 0.45 m, goal 0.35 m, the
# goals' reachability on the 0.35 m raster), at least 1 m away and with no upper distance
# (max_distance = inf), so they cover the whole reachable map (per room: A 4, B 14, C 15, D 5,
# E 16, F 10). Seed 8 was picked as typical of seeds 0-19 (straight-line share 0.016-0.125, mean
# 0.080; path / straight 1.21-1.30, mean 1.24).
# Difficulty (common/map_stats.py map_difficulty, docs/WORLD.md): 9.4% of the goals have a
# straight line from the start that a 0.25 m robot clears (cluttered 12.5%, validation 20.3%,
# sparse 59.4%); mean straight distance 6.64 m, mean shortest path 8.24 m (8-connected on the
# 0.25 m-clearance raster), mean path / straight 1.23 (cluttered 1.14, validation 1.15, sparse
# 1.06), longest path 14.4 m (cluttered 11.8 m).
start: [0.8, 0.8, 45.0]
goals:
  - [6.725, 8.875]
  - [7.825, 2.625]
  - [3.075, 4.175]
  - [7.825, 5.975]
  - [7.225, 9.025]
  - [6.675, 7.975]
  - [4.575, 8.075]
  - [7.275, 8.625]
  - [2.275, 7.625]
  - [8.975, 4.175]
  - [9.675, 4.125]
  - [3.825, 5.875]
  - [5.375, 3.425]
  - [4.825, 0.475]
  - [3.325, 3.725]
  - [5.575, 2.125]
  - [7.375, 2.525]
  - [5.775, 8.425]
  - [5.075, 0.575]
  - [1.675, 1.475]
  - [9.225, 2.625]
  - [3.325, 8.725]
  - [2.725, 1.825]
  - [9.025, 4.625]
  - [6.175, 4.575]
  - [5.125, 1.875]
  - [8.925, 5.725]
  - [0.625, 8.925]
  - [2.175, 4.225]
  - [3.125, 2.225]
  - [1.825, 4.525]
  - [8.675, 9.575]
  - [2.425, 2.425]
  - [3.975, 4.625]
  - [2.875, 4.225]
  - [5.525, 6.225]
  - [1.225, 5.525]
  - [7.675, 4.025]
  - [9.575, 4.125]
  - [7.125, 7.325]
  - [6.575, 4.025]
  - [2.375, 6.275]
  - [0.625, 5.475]
  - [8.975, 4.875]
  - [8.775, 0.575]
  - [1.075, 6.075]
  - [5.375, 4.475]
  - [6.575, 7.825]
  - [7.525, 2.475]
  - [7.975, 0.675]
  - [9.025, 8.075]
  - [8.525, 4.375]
  - [6.475, 4.075]
  - [2.725, 5.975]
  - [1.325, 2.175]
  - [1.825, 9.625]
  - [5.475, 1.125]
  - [7.825, 2.075]
  - [2.075, 3.675]
  - [0.625, 4.525]
  - [8.875, 9.375]
  - [7.325, 4.175]
  - [1.425, 6.225]
  - [5.275, 0.775]
