# Printed-like set (procedural stand-in for the paper's 3D-printed objects).
# Grasps are generated (top-down, antipodal, through the centroid); add a `grasp:` to override.
objects:
- id: support
  mesh: meshes/support.stl
  mass: 0.32
  friction: 0.6
- id: vase_1
  mesh: meshes/vase.stl
  mass: 0.22
  friction: 0.6
- id: vase_2
  mesh: meshes/vase.stl
  mass: 0.22
  friction: 0.6
- id: duck_1
  mesh: meshes/duck.stl
  mass: 0.18
  friction: 0.6
- id: duck_2
  mesh: meshes/duck.stl
  mass: 0.18
  friction: 0.6
- id: l_1
  mesh: meshes/l_shape.stl
  mass: 0.3
  friction: 0.6
- id: l_2
  mesh: meshes/l_shape.stl
  mass: 0.3
  friction: 0.6
