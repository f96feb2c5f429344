zenav_map: 1
name: train
# The training room (paper Figure 7a): 10 x 10 m, inner walls and mixed obstacles.
bounds: [0, 0, 10, 10]
walls:
  - [3.0, 0.0, 3.0, 2.5]
  - [7.0, 10.0, 7.0, 7.5]
  - [0.0, 5.0, 1.8, 5.0]
  - [10.0, 4.5, 8.4, 4.5]
rectangles:
  - {center: [5.0, 5.0], size: [1.2, 1.2], angle: 0}
  - {center: [7.8, 2.2], size: [0.8, 1.6], angle: 30}
  - {center: [2.2, 7.8], size: [1.4, 0.6], angle: -20}
circles:
  - {center: [5.6, 1.8], radius: 0.4}
  - {center: [8.3, 8.3], radius: 0.45}
  - {center: [1.5, 2.5], radius: 0.35}
polygons:
  - [[4.2, 7.4], [5.2, 7.4], [4.7, 8.3]]
