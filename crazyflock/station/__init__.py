"""The ground station: flight file -> firmware params -> preflight -> flight loop -> safety -> log.

`config` validates a flight file before any link opens; `params` layers and applies firmware
parameter sets; `link` holds the cflib links and the latest log-block states; `preflight` checks
each drone and arms; `flight` runs the sequence and its tick loop, wiring `clock` (real or
lockstep time), `safety` (findings every tick), `mission` (the pure phase machine), `shaping`
(setpoints), `fleet` (the only code that commands the drones) and `recorder` (events, ticks.csv
through `flightlog`, summary.json, the viz hand-off); `operator` hears SIGINT / SIGTERM.
"""
