# yaml-language-server: $schema=cell.schema.json
# The built-in simulated cell with all six DOFs (`vsd simulate --scenario six-dof`): the same
# hardware as cell-simulated.yaml. Every DOF is seen by signals that no other DOF explains:
#   X  dx, the stripe's edge, the hole's x      A  dx and the hole's x against the edge (80 mm
#   Y  dy, the hole's y                            apart in y), dy against the hole's y (60 mm in x)
#   Z  dz1 dz2 dz3                              B  dz3 against dz1/dz2 (150 mm apart in x)
#                                               C  dz1 against dz2 (80 mm apart in y)
cell:
  name: simulated-six-dof

robot:
  link: rsi
  rsi:
    transport: udp
    host: 127.0.0.1
    port: 49152             # `vsd simulate` takes any free port and tells the robot
    robot_address: 127.0.0.1
    cycle: 0.004
    mode: absolute          # a late reply makes the robot hold its offset
    realtime_priority: 50   # as a cell PC runs it (where permitted): the simulated robot is real-time too
    job_input: Tech.C11

sensors:
  dz1: {kind: optoncdt, url: simulated, start_of_range: 40, rate: 750}
  dz2: {kind: optoncdt, url: simulated, start_of_range: 40, rate: 750}
  dz3: {kind: optoncdt, url: simulated, start_of_range: 40, rate: 750}
  dx: {kind: optoncdt, url: simulated, start_of_range: 40, rate: 750}
  dy: {kind: optoncdt, url: simulated, start_of_range: 40, rate: 750}
  stripe: {kind: gocator, host: 127.0.0.1, rate: 100}
  # 160×120 Mono8 at 10 Hz: a small ROI the simulated hardware can render in real time
  camera: {kind: gige, host: 127.0.0.1, port: 3956, rate: 10, pixel_format: Mono8, width: 160, height: 120}

signals:
  dz1: {sensor: dz1, evaluation: distance}
  dz2: {sensor: dz2, evaluation: distance}
  dz3: {sensor: dz3, evaluation: distance}
  dx: {sensor: dx, evaluation: distance}
  dy: {sensor: dy, evaluation: distance}
  edge_x: {sensor: stripe, evaluation: edge_position}
  # the hole's centre in mm on the sheet (115 mm / 200 px focal length: 0.575 mm per pixel)
  hole_x: {sensor: camera, evaluation: hole_x, scale: 0.575, delay: 0.02}
  hole_y: {sensor: camera, evaluation: hole_y, scale: 0.575, delay: 0.02}

dofs:
  train: [X, Y, Z, A, B, C]
  control: [X, Y, Z, A, B, C]

training:
  range: {X: 1.5, Y: 1.5, Z: 1.5, A: 1.0, B: 1.0, C: 1.0}   # mm, degrees
  speeds: [1.0]            # mm/s and °/s: the camera's and the sensors' lag stays small against the range
  nominal_samples: 150

identification:
  method: weighted
  # the schema's default: on a busy 2-core machine the sensors lag the robot's poses by 50-190 ms
  # (measured at load 19), which costs six DOFs trained at 1 mm/s and 1°/s COD 0.96-0.98
  min_cod: 0.95
  max_condition: 100

control:
  gain: 0.7
  # on the estimate: the true error then stays within 0.01 mm and 0.01°
  tolerance: {X: 0.005, Y: 0.005, Z: 0.005, A: 0.005, B: 0.005, C: 0.005}
  hold: 0.0
  envelope: {X: 5, Y: 5, Z: 5, A: 2, B: 2, C: 2}
  rate: {X: 0.02, Y: 0.02, Z: 0.02, A: 0.002, B: 0.002, C: 0.002}
  form_deviation_limit: 0.3
  timeout: 30               # six DOFs at the rate limits take ~5 s on a busy machine
  link_timeout: 0.3        # the simulated robot shares a loaded 2-core machine with everything else
  target_timeout: 0.3      # … and so does the daemon that refreshes the targets

storage:
  directory: ./vsd-simulated-six-dof
