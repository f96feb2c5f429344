zenav_map: 1
name: sparse
# Unseen sparse test map (paper Figure 7b): 10 x 10 m, a few scattered obstacles.
bounds: [0, 0, 10, 10]
rectangles:
  - {center: [6.5, 6.5], size: [1.0, 1.0], angle: 15}
circles:
  - {center: [3.0, 6.5], radius: 0.5}
  - {center: [7.0, 3.0], radius: 0.4}
  - {center: [4.5, 2.8], radius: 0.3}
