# densepack defaults. Every value is validated by the pydantic models in core/config.py;
# SI units throughout (metres, radians, seconds). Values marked "paper" come from
# Qin et al., "Gripper-Aware Automatic Dense Packing of Irregular Objects", Table opt_config.
# Another config (densepack --config FILE) is laid over this file: it needs only what differs.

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
  cloud_spacing: 0.004              # mean spacing of sampled surface clouds (the planning gripper at 1.5x this)
  leaf_size: 10                     # paper: sphere-tree leaves hold at most 10 points
  contact_skin: 0.003               # object leaf spheres shrink by this, so touching surfaces do not count as collision
  gripper_clearance: 0.002          # gripper leaves grow by this: the gripper must not touch placed objects (a touching finger drags a neighbour up as it leaves)
  field_cell: 0.0025                # resolution of the precomputed distance fields
  insertion_check: true             # the object descends straight down: nothing of C_k may stand over any part of it
  insertion_cell: 0.001             # ... read on a heightmap of C_k this fine
  insertion_clearance: 0.0015       # ... each point of C_k standing over this much around it (execution error: a part
                                    #     tucked under a neighbour's flank scrapes it on the way down and lifts it)
  insertion_tolerance: 0.001        # ... a part may end this far below it (a resting underside reads its support's slope)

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
  stability_contact: 0.002          # support points this close to the heightmap below them carry the object
  stability_margin: 0.005           # the centroid must lie this far inside the support points (8 directions)
  stability_required: true          # a hard rule, like collision and bounds
  stability_support: hull           # the hull vertices may carry the object (surface: surface samples too; see README)
  stability_fallback: true          # nothing passes the rule: replan without it (paper objective); measured, such late L's settle level in pybullet
  frontier_gate: 0.70               # paper: frontier term active only while floor occupancy < 70 %
  cone_half_angle: 0.7853981633974483   # paper: 45 deg hard cone on the gripper approach axis
  feasibility_unit: 0.001           # penetration/overflow normaliser: 1 mm of summed depth scores 1.0
  packing_gap_samples: 64           # container leaf centres sampled for the packing-gap term
  feasible_tolerance: 0.001         # a pose is feasible when no leaf penetrates or overflows more than this

cma:
  population: 128                   # paper
  max_generations: 200              # paper
  sigma0: 1.0                       # paper, in the normalised search space
  start: scan                       # scan: restarts begin at the best distinct poses of a grid scan of the objective; random: the paper's random means
  scan_grid: [12, 24, 8]            # x, y, yaw points of the scan (2304 upright poses, about 6 generations' worth)
  scan_sigma0: 0.3                  # step size of a restart begun from the scan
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

lookahead:                          # beyond the paper: choose among the search's best poses by what each leaves for the coming objects
  objects: 2                        # coming objects a heightmap-only greedy fill tries after each pose (0: off, the paper's greedy choice); deeper forecasts packed YCB worse
  candidates: 6                     # distinct feasible poses compared, the search's best first
  cell: 0.010                       # the fill's grid (HM_Low's)
  yaws: 8

push:
  enabled: true
  step: 0.001                       # geometric push resolution
  max_distance: 0.30
  wall_touch: 0.003                 # object closer than this to the origin wall counts as touching it
  corridor_height: 0.010            # corridor cells higher than this behind the object count as occupied
  perceive_released: true          # push from the released object's perceived pose: plan + release drift let a push shove neighbours 11-15 mm

execution:                          # the skills (robot/skills.py), shared by the simulated and the real station
  transport_speed: 0.30             # m/s, Cartesian-linear moves in free space
  approach_speed: 0.05              # m/s, pre-grasp approach, lift, the last stretch above the goal
  descent_speed: 0.02               # m/s, the force-monitored descent
  push_speed: 0.015                 # m/s, the consolidation push
  neutral_yaw: 0.7853981633974483   # tcp yaw at the middle of the wrist joint's range (Panda joint 7 at 0)
  joint_speed: 0.35                 # free-space joint moves, fraction of the joint velocity limits
  transport_height: 0.20            # m above the workspace floor the fingertips travel at
  approach_offset: 0.04             # m: pre-grasp and pre-descent stand-off
  lift_height: 0.12                 # m lifted after the grasp
  baseline_samples: 10              # wrench samples averaged before a guarded motion
  collision_force_threshold: 8.0    # N: a force change this large while carrying is an unexpected contact
  carry_acceleration: 5.0           # m/s^2: plus the held part's mass x this (its own inertia; the sim peaks at 4.5)
  descent_force_threshold: 3.0      # N: the descent stops when Fz changes by more
  descent_overshoot: 0.015          # m: the descent runs at most this far below the planned height
  insertion_abort_margin: 0.015     # m: stopping more than this above the plan is an insertion abort
  release_opening: 0.004            # m: the jaws open this much wider than the grasp to release (the planner keeps the room)
  push_force_threshold: 3.0         # N: a push stops when the horizontal force changes by more
  push_overshoot: 0.003             # m: a push goes at most this far past where C_k says the object touches
  push_standoff: 0.006              # m: gap between finger and object before a push
  push_height_fraction: 0.3         # push contact height as a fraction of the object's height
  disturbance_distance: 0.010       # m: a placed object moving more is disturbed
  disturbance_angle: 0.17453292519943295  # rad (10 deg): a placed object tilting more is disturbed; a released
                                    # one resting more off its planned orientation fell over (recorded, not a failure)
  hold_fraction: 0.8                # the object must rise this fraction of the lift to count as grasped

sim:                                # the pybullet station (robot/sim)
  time_step: 0.004166666666666667   # s (240 Hz)
  solver_iterations: 50
  sleep_threshold: 0.0              # m^2/s^2 + rad^2/s^2: a part below it for 2 s sleeps until touched; 0 = never (see README)
  gui: false                        # true opens the pybullet window (densepack pack --gui)
  finger_friction: 1.5              # pad friction (pybullet multiplies it with the object's)
  finger_spinning_friction: 0.05
  ft_rate: 120.0                    # Hz, wrist F/T samples: a whole number of steps (2 at 240 Hz)
  ft_force_noise: 0.05              # N, white noise per axis
  ft_torque_noise: 0.003            # N m
  perception_position_noise: 0.001  # m: oracle perception's error on the staged object's position
  perception_yaw_noise: 0.005       # rad: ... and on its yaw
  cache_dir: null                   # convex decompositions and the fin-ray URDF; null = ~/.cache/densepack
  convex_ratio: 0.92                # objects below this fraction of their hull volume are decomposed (CoACD)
  decomposition_threshold: 0.05     # CoACD concavity: lower = more, tighter convex parts
  cameras:                          # two RealSense-like cameras, far side of the table, left and right
    - name: d415
      model: D415
      width: 848
      height: 480
      fx: 616.0
      fy: 616.0
      cx: 424.0
      cy: 240.0
      position: [0.95, -0.30, 0.65]   # base: where it truly stands (calibration must find it)
      target: [0.47, 0.13, 0.0]       # the point it looks at
      baseline: 0.055                 # m, stereo baseline
      subpixel: 0.08                  # px, disparity noise: sigma_z = z^2 * subpixel / (fx * baseline)
      min_depth: 0.3
      max_depth: 3.0
      edge_step: 0.01                 # m: pixels next to a depth step larger than this ...
      edge_hole_rate: 0.5             # ... lose their return this often
      flying_pixel_rate: 0.0          # ... or return a depth mixed between both sides this often (flying pixels)
      dropout_rate: 0.003
      color_noise: 2.0                # grey levels RMS
    - name: d455
      model: D455
      width: 848
      height: 480
      fx: 426.0
      fy: 426.0
      cx: 424.0
      cy: 240.0
      position: [0.95, 0.60, 0.65]
      target: [0.47, 0.13, 0.0]
      baseline: 0.095
      subpixel: 0.08
      min_depth: 0.3
      max_depth: 3.0
      edge_step: 0.01
      edge_hole_rate: 0.5
      flying_pixel_rate: 0.0
      dropout_rate: 0.003
      color_noise: 2.0

layout:                             # where things stand on the table, sim and real alike
  ws_origin: [0.40, -0.1524, 0.005]   # base-frame position of the container's inner floor corner
  staging_center: [0.45, 0.38]        # base x, y of the staging area
  staging_half_size: [0.03, 0.03]     # random staging positions within this
  wall_thickness: 0.006

perception:                         # the camera pipeline (core/perception, robot/perception.py), sim and real alike
  source: cameras                   # cameras | oracle (sim only: ground truth plus the sim.perception_* noise)
  marker:                           # the ArUco marker lying on the table: every camera calibrates on it
    dictionary: DICT_4X4_50
    id: 7
    length: 0.16                    # m, black square; at 10 cm the corner pixels left 4-8 mm of camera-pose error
    position: [0.72, 0.13, 0.0005]  # base, marker centre (z: the printed sheet's surface)
    yaw: 0.0
  calibration_captures: 10          # colour frames per camera, their SE(3) mean
  level_on_table: true              # ... then each camera turned about the marker until the table in its depth is level
  moved_tilt: 0.3                   # deg: a camera whose table tilts more than this since calibration has moved (0: off)
  moved_shift: 0.003                # m: ... or whose table shifts more than this (0: off)
  captures: 10                      # depth frames per camera averaged in each perceive step
  min_valid_fraction: 0.5           # a pixel keeps its depth when half the captures returned one
  min_depth_coverage: 0.2           # a camera with depth on fewer pixels than this is faulted
  flying_pixel_step: 0.0            # m: a pixel with no neighbour this close in depth on either side (a row, column or
                                    # diagonal) is a flying pixel, mixed across an edge: it takes a nearer surface's
                                    # depth beside it, or goes. 0: off (the default; 0.01 for a real D4xx's flying
                                    # pixels, though it can lower a curved part's edge-on silhouette a 5 mm column)
  voxel: 0.002                      # m, merged-cloud voxel
  plane_distance: 0.004             # m, RANSAC table inliers; points this close above the table go too
  plane_iterations: 300
  fill_sides: true                  # C_k's unseen sides filled down to the lower neighbouring column
  fill_cell: 0.004                  # m, grid of that fill
  remember_placed: true             # columns no camera sees take the placed objects' models, re-located each step
  container_inset: 0.003            # m, C_k crop inside the walls
  container_floor_clearance: 0.003  # m, ... and above the container floor
  staging_margin: 0.11              # m, the staging crop: the staging area grown by this (a banana is 19 cm long)
  dbscan_eps: 0.008                 # m, DBSCAN neighbourhood
  dbscan_min_points: 10
  min_cluster_points: 150           # smaller clusters are noise
  crowded_fraction: 0.25            # a second cluster with a quarter of the largest's points is a second object ...
  crowded_gap: 0.03                 # m: ... as is one further than this from it (nearer and smaller: a piece of it)
  icp_yaws: 12                      # initial yaws per catalog shape
  icp_max_distance: 0.015           # m, coarse ICP correspondence distance (the fine stage uses a third)
  icp_iterations: 40
  model_spacing: 0.002              # m, catalog surface samples for matching
  unrecognised_chamfer: 0.004       # m: a best match worse than this is "unrecognised object"
  touching_margin: 0.01             # m: unrecognised and spanning more than the best match by this: "objects touching"
  threads: 1                        # open3d's CPU threads (0: all); more than 1 makes ICP, and the plans, differ run to run

hardware:                           # the real station (robot/real); addresses live in config/panda.yaml
  panda:
    host: null                      # the robot's FCI address
    realtime: false                 # true on the real station (PREEMPT_RT kernel)
    connect_timeout: 10.0           # s the robot and the hand each have to answer a connection
    dynamics_factor: 0.2
    max_speed: 0.5                  # m/s, commanded speeds above are refused
    collision_force: 40.0           # N, the robot's reflex, above both guards
    collision_torque: 30.0          # N m
    workspace_lo: [0.15, -0.50, 0.0]
    workspace_hi: [0.85, 0.60, 0.75]
    home: [0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.7853981633974483]
    guard_rate: 100.0               # Hz, guard polling during a motion
    reaction_margin: 2.0            # the robot's own force reaction at 2x the guard's threshold
    gripper_speed: 0.05             # m/s
  ft:
    host: null                      # the Net F/T box's address
    port: 49152
    http_port: 80                   # its web server: counts per unit, units and rate read from it (0: off)
    counts_per_force: 1000000.0
    counts_per_torque: 1000000.0
    rate: 100.0
    timeout: 1.0
    max_age: 0.2                    # s, a newest sample older than this is a silent box
    mount_rpy: [0.0, 0.0, 0.0]      # rad, the sensor frame in the flange frame
    bias_samples: 20
    stack_height: null              # m, flange to the hand through the sensor and its plates: measure it
    hand_mass: null                 # kg below the sensor; each perceive step zeroes it with that weight taken out
  cameras: []                       # RealSense cameras by serial (or playback file)

server:                             # densepack serve
  host: 127.0.0.1
  port: 8000                        # 0: any free port
  viewer_port: 8080                 # the live 3D view (viser); null: none, 0: any free port
  token: null                       # null: DENSEPACK_TOKEN, none if unset
  db_url: null                      # null: DENSEPACK_DB_URL, else sqlite under var/
  catalog: null                     # null: the printed-like set
  station: sim                      # sim: the pybullet Panda; real: the devices under hardware
