# six_obstacle with Crazyswarm-style choreography: the six drones take off on an uploaded
# trajectory (each drone's own high-level planner, start_trajectory relative to where it sits),
# flock behind a leader that flies a poly trajectory over the post, and land on the takeoff
# trajectory flown reversed. Trajectories: flights/trajectories/ (tools/make_trajectories.py).
#   crazyflock fly flights/six_choreo.yaml --dry-run     # the same flight on the mock radio
#   crazyflock fly flights/six_choreo.yaml               # real drones (asks to confirm)
# World frame = the Lighthouse frame (metres). Paths are relative to this file.
name: six_choreo
description: six drones, trajectory takeoff and landing, a poly-trajectory leader over one post

drones:                       # start: where each drone sits before takeoff (checked in preflight)
  # two Crazyradios, three drones each (330 transactions/s of a dongle's ~500 at 100 Hz: docs/hardware.md,
  # "Radio budget"), one channel per radio; six on one dongle lose packets and fail preflight
  - {uri: radio://0/80/2M/E7E7E7E701, start: [-1.80, -0.30], type: cf21_lighthouse}
  - {uri: radio://0/80/2M/E7E7E7E702, start: [-1.80,  0.00], type: cf21_lighthouse}
  - {uri: radio://0/80/2M/E7E7E7E703, start: [-1.80,  0.30], type: cf21_lighthouse}
  - {uri: radio://1/60/2M/E7E7E7E704, start: [-1.50, -0.30], type: cf21_lighthouse}
  - {uri: radio://1/60/2M/E7E7E7E705, start: [-1.50,  0.00], type: cf21_lighthouse}
  - {uri: radio://1/60/2M/E7E7E7E706, start: [-1.50,  0.30], type: cf21_lighthouse}

arena:                        # geofence: leaving this box lands the flight (5 x 5 m, 2 base stations)
  min: [-2.5, -2.5, 0.0]
  max: [ 2.5,  2.5, 1.6]

obstacles:                    # physical posts (world centre and radius, m)
  - {center: [0.0, 0.0], radius: 0.3}

leader:                       # the virtual leader the flock follows: x, y of a poly trajectory
  trajectory: trajectories/arc_leader.csv   # Crazyswarm CSV, world frame; 9 s over the post
  timescale: 1.0              # > 1: slower (as Crazyswarm2's timescale)

altitude_m: 0.6
takeoff:                      # start_trajectory on every drone (relative: from where it sits)
  trajectory: trajectories/rise.csv   # rises 0.6 m in 3.25 s with a 0.12 m hook in +x
  relative: true
hover_s: 2.0                  # hover after the leader's trajectory ends, then land
land:                         # the planned landing; any other landing is the high-level land
  trajectory: trajectories/rise.csv
  reverse: true               # the takeoff flown backwards: down to the floor
land_s: 2.5                   # the high-level land (interrupt, safety, lost drone)

model: ../models/stgnn_l3_general.onnx   # STGNN L=3 trained on N = 20, 50, 100 (docs/learning.md)
control:
  rate_hz: 100                # must equal 1 / the model's dt
  setpoint: velocity          # velocity: integrate u into world velocity setpoints; position: into positions
  velocity_lead_s: 0.4        # feed u forward through the drones' velocity response (firmware PID: ~0.1 s dead + 0.3 s lag, docs/flying.md)
  predict_s: 0.1              # the policy sees positions 0.1 s ahead: the attitude loop answers ~0.1 s late (docs/flying.md)

comm:                         # emulated drone-to-drone radio, policy frame
  range: 1.0                  # must equal the model's Rc
  loss: 0.0
  latency_ticks: 0

frame:                        # p_world = offset + scale * p_policy
  offset: [0.0, 0.0]
  scale: 0.8

safety:
  min_separation_m: 0.15      # any pair closer: land
  collision_distance_m: 0.10  # counted as a collision in the summary
  max_speed_mps: 0.8          # velocity setpoints are clamped to this
  max_accel_mps2: 3.0         # policy u (world units) is clamped to this
  min_battery_v: 3.4
  link_timeout_s: 0.3         # no state for this long: the drone is lost
  landing_timeout_s: 8.0
  start_tolerance_m: 0.3      # preflight: each drone within this of its start
  max_position_variance: 0.01 # kalman.varPX/varPY above this (m^2): position lost
  min_base_stations: 1
  radio_max_packets_per_s: 500 # per Crazyradio: the legacy protocol's documented figure (warns above)
  max_link_delay_ms: 30         # one-way link delay (echo round trip / 2) above this: no flight / land
  on_position_lost: stop       # Lighthouse lost: stop that drone's motors (or: land, blind)

firmware_params: ../firmware_params/cf21_lighthouse.yaml

dry_run:                      # only with --dry-run: the mock radio's noise and faults
  seed: 0
  crazyradio_tps: 500         # each Crazyradio's transactions/s, shared by its drones (0: unlimited)
  battery_v: 4.1
  all: {position_noise_m: 0.002, latency_ms: 2.0, jitter_ms: 1.0}
  drones: {}
