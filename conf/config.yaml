# sphere-track: the default experiment. Every group below is a folder of conf/; override any of them
# on the command line, e.g. `sphere-track run planner=vanmpc trajectory=gerono seed=3`.
defaults:
  - planner: vanmpc
  - terrain: grass
  - trajectory: sine
  - uncertainty: none
  - robot: rotunbot
  - controller: smc
  - backend: sim
  - metrics: paper
  - _self_
  - experiment: null   # experiment=table1|table2|varied|paper: the paper's sweeps (an unknown name is an error)
  - override hydra/job_logging: sphere_track

seed: 0                 # seeds every stochastic element of a run (terrain disturbances); recorded in metrics.json
initial_pose: null      # [X, Y, phi]; null = the reference's start position with heading 0, as in the paper's figures
progress: true          # Rich progress bar of simulated time, on a terminal only (off in sweeps and tests)
log_mcap: true          # write run.mcap (Foxglove) in the run dir
live: false             # also serve the run's topics to Foxglove live (WebSocket, loopback only); `run --live` sets it
live_port: 8765         # the live view's port on 127.0.0.1 (Foxglove's default); 0 = any free port
realtime: false         # pace a simulation to the wall clock (to watch it live); a robot run is paced by its link anyway

hydra:
  run:
    dir: runs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${planner.name}_${terrain.name}_${trajectory.name}_${uncertainty.name}
  sweep:
    dir: runs/${now:%Y-%m-%d}/${now:%H-%M-%S}_sweep
    subdir: ${hydra.job.num}_${planner.name}_${terrain.name}_${trajectory.name}_${uncertainty.name}_s${seed}
  job:
    chdir: false
