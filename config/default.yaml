# densepack defaults. Every value is validated by the pydantic models in core/config.py;
# SI units throughout (metres, radians, seconds). Values marked "paper" come from
# Qin et al., "Gripper-Aware Automatic Dense Packing of Irregular Objects", Table opt_config.

container:
  inner: [0.1524, 0.3048, 0.1016]   # x, y, z inner size (6 x 12 x 4 in)
  height_limit: 0.105               # objects must lie below this (the vase height) to count as placed

gripper:                            # fin-ray fingers on a Panda hand; planner and simulator share it
  palm: [0.063, 0.204, 0.065]       # hand body along tcp x (depth), y (jaw axis), z
  finger_length: 0.105             # long fin-ray fingers keep the palm above the rim for most grasps
  finger_width: 0.022
  finger_base_thickness: 0.018      # fin-ray wedge: thick at the palm, thin at the tip
  finger_tip_thickness: 0.006
  pad_offset: 0.018                 # tcp sits this far above the fingertips
  max_opening: 0.080                # Panda hand stroke
  grasp_force: 40.0                 # N

heightmap:
  cell: 0.005                       # paper: 5 mm cells
  grounding: paper                  # paper: Eq. zground; per_cell: lowest drop that clears every cell (as HM drops)

geometry:
  cloud_spacing: 0.004              # mean spacing of sampled surface clouds (the palm at twice this)
  leaf_size: 10                     # paper: sphere-tree leaves hold at most 10 points
  contact_skin: 0.003               # object leaf spheres shrink by this, so touching surfaces do not count as collision
  gripper_clearance: 0.0            # gripper leaves grow by this: the gripper must not touch placed objects
  field_cell: 0.0025                # resolution of the precomputed distance fields

objective:
  weights:                          # paper Table opt_config
    volume: 2.0
    centroid: 2.0
    packing_gap: 2.0
    height_max: 10.0
    height_centroid: 5.0
    frontier: 10.0
    collision: 50.0
    bounds: 50.0
    orientation_cone: 50.0
    orientation_tilt: 4.0
    stability: 50.0                 # not in the paper: centroid outside its support region tips over in physics
  wall_clearance: 0.005             # planned poses keep 5 mm from the walls (perception/grasp drift); the push closes it
  stability_contact: 0.002          # hull points this close to the heightmap below them support the object
  stability_margin: 0.005           # the centroid must lie this far inside the support points' xy box
  stability_required: true          # a hard rule, like collision and bounds
  frontier_gate: 0.70               # paper: frontier term active only while floor occupancy < 70 %
  cone_half_angle: 0.7853981633974483   # paper: 45 deg hard cone on the gripper approach axis
  feasibility_unit: 0.001           # penetration/overflow normaliser: 1 mm of summed depth scores 1.0
  packing_gap_samples: 64           # container leaf centres sampled for the packing-gap term
  feasible_tolerance: 0.001         # a pose is feasible when no leaf penetrates or overflows more than this

cma:
  population: 128                   # paper
  max_generations: 200              # paper
  sigma0: 1.0                       # paper, in the normalised search space
  patience: 50                      # paper: stop a restart after this many generations without improvement
  restarts: 3                       # paper: independent instances with distinct seeds, best kept
  improvement_tol: 1.0e-2           # an improvement smaller than this (score units) does not reset patience
  tol_fun: 1.0e-3                   # stop a restart once half its population scores within this of its best (0: off)
  infeasible_retries: 1             # extra rounds of 3 restarts (fresh seeds) when a round finds nothing feasible; 0 = paper
  seed: 0
  device: cpu                       # cpu | cuda

hm:
  low:
    cell: 0.010                     # paper: HM_Low 10 mm xy step
    yaws: 8                         # paper: yaw step pi/4
  high:
    cell: 0.005                     # paper: HM_High 5 mm step
    yaws: 16
  tie_break: 0.01                   # c in score = sum(heightmap) + c * (x + y) / cell, per cell of travel
  filter_batch: 512                 # candidates checked per batch by the composite-body hard filter

push:
  enabled: true
  step: 0.001                       # geometric push resolution
  max_distance: 0.30
  wall_touch: 0.003                 # object closer than this to the origin wall counts as touching it
  corridor_height: 0.010            # corridor cells higher than this behind the object count as occupied
  pusher_width: 0.02                # gripper footprint behind the object during a push
