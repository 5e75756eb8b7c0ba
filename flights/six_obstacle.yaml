# The paper's real-robot experiment: six Crazyflie 2.1 flock behind a virtual leader past a post.
#   crazyflock fly flights/six_obstacle.yaml --dry-run     # the same flight on the mock radio
#   crazyflock fly flights/six_obstacle.yaml               # real drones (asks to confirm)
# World frame = the Lighthouse frame (metres). Paths are relative to this file.
name: six_obstacle
description: six drones, one obstacle on the leader's path, STGNN L=3 policy at 100 Hz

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

leader:                       # the virtual leader the flock follows
  start: [-1.65, 0.0]
  waypoints: [[1.6, 0.0]]
  speed: 0.5                  # world m/s (0.625 m/s in the policy frame at scale 0.8)

altitude_m: 0.6
takeoff_s: 2.5
hover_s: 2.0                  # hover after the leader's trajectory ends, then land
land_s: 2.5

model: ../models/stgnn_l3_general.onnx   # STGNN L=3 trained on N = 20, 50, 100 (docs/learning.md)
control:
  rate_hz: 100                # must equal 1 / the model's dt
  setpoint: velocity          # velocity: integrate u into world velocity setpoints; position: into positions
  velocity_lead_s: 0.25       # kept: on the calibrated twin 0.4 + predict_s 0.1 gave a smaller dmin and one collision at +20 ms (docs/flying.md)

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
  separation_horizon_s: 0.0    # > 0: also land when a pair closing at its speed would pass min_separation_m within this + link delay (off: docs/flying.md)

firmware_params: ../firmware_params/cf21_lighthouse.yaml

dry_run:                      # only with --dry-run: the mock radio's noise and faults
  seed: 0
  crazyradio_tps: 500         # each Crazyradio's transactions/s, shared by its drones (0: unlimited)
  battery_v: 4.1
  all: {position_noise_m: 0.002, latency_ms: 2.0, jitter_ms: 1.0}
  drones: {}
