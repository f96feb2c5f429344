zenav_map: 1
name: empty
# An easy 6 x 6 m room with one obstacle: for smoke tests and the CI learning test.
bounds: [0, 0, 6, 6]
circles:
  - {center: [3.0, 3.0], radius: 0.3}
