# yaml-language-server: $schema=cell.schema.json
# The built-in simulated cell (simulators/physics/example.py), run by `vsd simulate`: five
# optoNCDT lasers on ptys, the Gocator stripe sensor on loopback TCP, a GigE camera over
# the part's hole on loopback UDP, a KUKA over RSI UDP on loopback. `vsd simulate` starts the simulated hardware, fills in the pty paths and
# ports it got (the `simulated` placeholders below) and runs the daemon on the result, so
# this file is also a working example of a cell's configuration.
cell:
  name: simulated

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
  # the hole's centre in mm on the sheet (115 mm / 200 px focal length: 0.575 mm per pixel);
  # delay 0: the camera's timestamp latch stamps each frame at its exposure
  hole_x: {sensor: camera, evaluation: hole_x, scale: 0.575, delay: 0.0}
  hole_y: {sensor: camera, evaluation: hole_y, scale: 0.575, delay: 0.0}

dofs:
  train: [X, Y, Z]
  control: [X, Y, Z]

training:
  range: {X: 1.5, Y: 1.5, Z: 1.5}
  speeds: [2.0]
  nominal_samples: 150

identification:
  method: weighted
  min_cod: 0.98            # stop and go (3964R) keeps the play on one side: a step offset of ~0.07 mm
  max_condition: 100

control:
  gain: 0.7
  tolerance: {X: 0.005, Y: 0.005, Z: 0.005}   # on the estimate: the true error then stays within 0.01 mm
  hold: 0.0
  envelope: {X: 5, Y: 5, Z: 5, A: 0.5, B: 0.5, C: 0.5}
  rate: {X: 0.02, Y: 0.02, Z: 0.02, A: 0.002, B: 0.002, C: 0.002}
  form_deviation_limit: 0.3
  timeout: 20               # near the target a step back through the joint play (up to 0.1 mm
                            # at Kp × error per sample) takes seconds, more on a busy machine
  link_timeout: 0.3        # the simulated robot shares a loaded 2-core machine with everything else
  target_timeout: 0.3      # … and so does the daemon that refreshes the targets

storage:
  directory: ./vsd-simulated
