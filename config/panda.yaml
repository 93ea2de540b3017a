# The real station: a Franka Panda with the fin-ray gripper, an ATI Net F/T on the wrist and two
# RealSense cameras. Edit the addresses and serials for your cell; everything not set here comes
# from config/default.yaml. Try it with:  densepack --config config/panda.yaml check-hardware
server:
  station: real                   # densepack serve --config config/panda.yaml drives these devices

layout:                           # where the container and the staging area stand, base frame (m)
  ws_origin: [0.40, -0.1524, 0.005]   # the container's inner floor corner at its smallest x, y: measure
                                      # it on your cell; the walls run along base x (152.4 mm) and y
  staging_center: [0.45, 0.38]        # where the operator puts the next object
  staging_half_size: [0.03, 0.03]

perception:
  marker:                         # the ArUco marker both cameras calibrate on, fixed on the table
    dictionary: DICT_4X4_50
    id: 7
    length: 0.16                  # m, the black square's side as printed
    position: [0.72, 0.13, 0.0005]  # m, base: its centre (z: the sheet's surface); measure it
    yaw: 0.0                      # rad about base z
  flying_pixel_step: 0.01         # m: a D4xx mixes depth across edges into points in mid-air; settle them
                                  # (default.yaml: off in the sim, whose cameras mix none unless told to)

hardware:
  panda:
    host: 172.16.0.2              # the robot's FCI address (Desk: Settings > Network)
    realtime: true                # needs a PREEMPT_RT kernel; false only for testing off the robot
    dynamics_factor: 0.2          # franky's global velocity/acceleration/jerk factor
    max_speed: 0.5                # m/s: commanded Cartesian speeds above this are refused
    collision_force: 40.0         # N: the robot's reflex, above both guards (descent 3 N, carry 8 N)
    collision_torque: 30.0        # N m
    workspace_lo: [0.15, -0.50, 0.0]    # m, base: commanded tcp positions outside this box are refused
    workspace_hi: [0.85, 0.60, 0.75]
    reaction_margin: 2.0          # the robot's own force reaction fires at 2x a guard's threshold
  ft:
    host: 192.168.1.1             # the Net F/T box (factory default address)
    port: 49152
    http_port: 80                 # the box's web server: counts per unit, units and rate are read from it
    counts_per_force: 1000000     # used only where its web server does not answer (cfgcpf)
    counts_per_torque: 1000000    # (cfgcpt)
    rate: 100                     # Hz, likewise (the box's RDT output rate)
    timeout: 1.0
    mount_rpy: [0.0, 0.0, 0.0]    # rad: the sensor frame on the flange, as your adapter mounts it
    stack_height: null            # m: flange to the hand's mounting face through the sensor and its
                                  # adapter plates (e.g. 0.0157 sensor + 2 x 0.01 plates); measure yours:
                                  # the arm refuses to connect until it is set, every pose would be off by it
    hand_mass: null               # kg hanging below the sensor (hand, fingers, lower plate): set it to take
                                  # the hand's weight out of the zeroing (else tilts read part of it as force)
  cameras:
    - name: d415
      serial: null                # set it (quoted): printed on the camera; `rs-enumerate-devices` lists them
    - name: d455
      serial: null
