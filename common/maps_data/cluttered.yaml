zenav_map: 1
name: cluttered
# Unseen cluttered test map (paper Figure 7c): 10 x 10 m, many obstacles, narrow passages.
bounds: [0, 0, 10, 10]
walls:
  - [0.0, 3.5, 2.5, 3.5]
  - [10.0, 6.5, 7.5, 6.5]
  - [5.0, 10.0, 5.0, 8.3]
rectangles:
  - {center: [3.6, 5.6], size: [0.8, 0.8], angle: 0}
  - {center: [6.4, 4.4], size: [1.0, 0.6], angle: 40}
  - {center: [7.8, 8.4], size: [0.6, 1.2], angle: 0}
  - {center: [2.0, 8.2], size: [1.0, 0.5], angle: 10}
  - {center: [8.2, 1.6], size: [0.7, 0.7], angle: 45}
circles:
  - {center: [5.0, 6.6], radius: 0.35}
  - {center: [2.0, 1.6], radius: 0.4}
  - {center: [4.6, 2.2], radius: 0.35}
  - {center: [6.4, 2.4], radius: 0.3}
  - {center: [8.6, 4.4], radius: 0.35}
  - {center: [3.2, 7.4], radius: 0.3}
  - {center: [6.6, 8.0], radius: 0.3}
polygons:
  - [[1.2, 5.2], [2.0, 5.4], [1.6, 6.2]]
  - [[7.0, 5.4], [7.8, 5.2], [7.6, 5.9]]
