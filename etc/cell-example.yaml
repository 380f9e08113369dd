# yaml-language-server: $schema=cell.schema.json
# A real cell: a KUKA KR C4 over RSI (UDP, 4 ms), three optoNCDT laser distance sensors, a
# Gocator over a door gap and a GigE camera over a locating hole. Check it with
#   vsd check-config etc/cell-example.yaml
# then write the robot controller's files with
#   vsd export-robot-config etc/cell-example.yaml --out robot-files
cell:
  name: door-left-3

robot:
  link: rsi
  rsi:
    transport: udp
    port: 49152
    robot_address: 192.168.1.147    # only this address is answered
    pc_address: 192.168.1.100       # this PC on the robot network: the robot's IP_NUMBER
    cycle: 0.004                    # IPO_FAST; 0.012 for IPO
    sentype: ImFree                 # SENTYPE of the robot's RSI config
    mode: relative                  # must match the RSI context
    element: RKorr
    realtime_priority: 50           # SCHED_FIFO where permitted
    job_input: Tech.C11             # the robot's job request (1 train, 2 correct)

sensors:
  laser1: {kind: optoncdt, url: /dev/ttyUSB0, model: ild1402, measuring_range: 50, start_of_range: 40}
  laser2: {kind: optoncdt, url: /dev/ttyUSB1, model: ild1402, measuring_range: 50, start_of_range: 40}
  laser3: {kind: optoncdt, url: /dev/ttyUSB2, model: ild1320, measuring_range: 25, start_of_range: 25, rate: 2000}
  stripe: {kind: gocator, host: 192.168.1.10, rate: 500}
  camera: {kind: gige, host: 192.168.2.20, rate: 25, packet_size: 9000}   # camera network

signals:                            # evaluations of the sensors' data
  flush1: {sensor: laser1, evaluation: distance, window: 5}
  flush2: {sensor: laser2, evaluation: distance, window: 5}
  flush3: {sensor: laser3, evaluation: distance}
  edge:   {sensor: stripe, evaluation: edge_position, min_step: 2.0}
  step:   {sensor: stripe, evaluation: step_height}
  tilt:   {sensor: stripe, evaluation: base_line_angle}
  hole:   {sensor: camera, evaluation: hole_x}

control_signals:                    # the matrix C of thesis 3.3, as an engineer writes it
  flush_mean: 0.5*flush1 + 0.5*flush2
  flush_twist: flush1 - flush2
  flush3: flush3
  edge: edge
  step: step
  tilt: tilt
  hole: hole

dofs:
  train: [X, Y, Z, A]
  control: [X, Y, Z, A]

training:
  range: {X: 2.0, Y: 2.0, Z: 2.0, A: 0.5}   # mm, degrees
  speeds: [1.0]
  dual_speed: [0.5, 2.0]            # thesis 6.3.3: both hysteresis parts in one trace
  cycles: 1
  nominal_samples: 250

identification:
  method: lasso
  cod_drop: 0.05
  compensate_hysteresis: true
  min_cod: 0.95
  max_condition: 50

control:
  gain: 0.5
  tolerance: {X: 0.01, Y: 0.01, Z: 0.01, A: 0.01}
  hold: 0.12
  envelope: {X: 5, Y: 5, Z: 5, A: 0.5}
  rate: {X: 0.02, Y: 0.02, Z: 0.02, A: 0.002}
  form_deviation_limit: 0.5
  joint_play: auto        # land steps (async and sync) through the model's joint play; off: plain
  timeout: 10

storage:
  directory: /var/lib/vsd/door-left-3

metrics:
  address: 127.0.0.1:9108
