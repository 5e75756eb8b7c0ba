# A 20-drone flight for the mock radio only (simulation_only: refuses to fly without --dry-run).
# The training scenario's layout at frame.scale 1.25 (the policy's spacing 25 % wider in the room;
# the world leader's 1 m/s is 0.8 m/s for the policy) through two posts. Five Crazyradios (radio://0..4,
# four drones each: ~440 packets/s per radio at 100 Hz, under the ~500 a dongle carries), one channel each.
#   crazyflock fly flights/swarm20_sim.yaml --dry-run
name: swarm20_sim
description: 20 simulated drones, two obstacles, scale 1.25 (the training scenario's layout, tuned for the firmware loop)
simulation_only: true
drones:
  - {uri: radio://0/20/2M/E7E7E7E701, start: [-5.00, -0.90]}
  - {uri: radio://0/20/2M/E7E7E7E702, start: [-5.00, -0.30]}
  - {uri: radio://0/20/2M/E7E7E7E703, start: [-5.00, 0.30]}
  - {uri: radio://0/20/2M/E7E7E7E704, start: [-5.00, 0.90]}
  - {uri: radio://1/35/2M/E7E7E7E705, start: [-4.40, -0.90]}
  - {uri: radio://1/35/2M/E7E7E7E706, start: [-4.40, -0.30]}
  - {uri: radio://1/35/2M/E7E7E7E707, start: [-4.40, 0.30]}
  - {uri: radio://1/35/2M/E7E7E7E708, start: [-4.40, 0.90]}
  - {uri: radio://2/50/2M/E7E7E7E709, start: [-3.80, -0.90]}
  - {uri: radio://2/50/2M/E7E7E7E70A, start: [-3.80, -0.30]}
  - {uri: radio://2/50/2M/E7E7E7E70B, start: [-3.80, 0.30]}
  - {uri: radio://2/50/2M/E7E7E7E70C, start: [-3.80, 0.90]}
  - {uri: radio://3/65/2M/E7E7E7E70D, start: [-3.20, -0.90]}
  - {uri: radio://3/65/2M/E7E7E7E70E, start: [-3.20, -0.30]}
  - {uri: radio://3/65/2M/E7E7E7E70F, start: [-3.20, 0.30]}
  - {uri: radio://3/65/2M/E7E7E7E710, start: [-3.20, 0.90]}
  - {uri: radio://4/80/2M/E7E7E7E711, start: [-2.60, -0.90]}
  - {uri: radio://4/80/2M/E7E7E7E712, start: [-2.60, -0.30]}
  - {uri: radio://4/80/2M/E7E7E7E713, start: [-2.60, 0.30]}
  - {uri: radio://4/80/2M/E7E7E7E714, start: [-2.60, 0.90]}
arena: {min: [-6.0, -3.0, 0.0], max: [6.0, 3.0, 2.0]}
obstacles:
  - {center: [-0.8, 0.0], radius: 0.5}
  - {center: [1.7, 0.35], radius: 0.4}
leader: {start: [-3.8, 0.0], waypoints: [[4.0, 0.0]], speed: 1.0}
altitude_m: 1.0
takeoff_s: 2.5
hover_s: 2.0
land_s: 2.5
model: ../models/stgnn_l3_general.onnx   # STGNN L=3 trained on N = 20, 50, 100 (docs/learning.md)
# predict_s: the policy sees each drone's position carried 60 ms (+ its state age) ahead at its
# velocity -- about the mock Crazyflie's delay from a state to acting on the answer (40 ms attitude
# lag + setpoint transport). The policy's close-range avoidance was learned on a world that
# answers at once; without it, pairs came within 0.14-0.16 m of each other (limit 0.15) and the
# station landed everyone in about half of the real-time runs (docs/notes/station-experiments.md).
# On the calibrated twin (the firmware PID's ~0.1 s slower loop) the scale-1 file with predict_s
# 0.06 came within 0.144-0.149 m (limit 0.15) and the station landed it. Re-fitted for that loop
# (docs/flying.md, "On the calibrated twin"): frame.scale 1.25, predict_s 0.25 (the policy sees
# positions about a dead time + part of the lag ahead), max_speed 1.3 and max_accel 3 (the start's
# 1.3 m/s closing transient is what the loop could not stop); no one of these alone completes.
control: {rate_hz: 100, setpoint: velocity, viz_hz: 10, predict_s: 0.25}
comm: {range: 1.0, loss: 0.0, latency_ticks: 0}
frame: {offset: [0.0, 0.0], scale: 1.25}
safety:
  min_separation_m: 0.15
  collision_distance_m: 0.10
  max_speed_mps: 1.3
  max_accel_mps2: 3.0
  link_timeout_s: 0.5
  landing_timeout_s: 10.0
dry_run: {seed: 0, all: {position_noise_m: 0.002}}
