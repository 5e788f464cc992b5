# A bootstrap over buses of the bus-engine estimates, as a sweep: each of the 200 trials
# refits both stages (the mileage increments, then θ) on the buses of
# configs/data/bus_engine_panel.csv (100 buses × 120 months, simulated from Rust's group-4
# estimates) drawn with replacement, seeded by the trial's seed (data.resample). In
# sweep.json and summary.csv, the sd of estimate/theta_1 and estimate/RC over the trials is
# the bootstrap standard error.
# torch-irl sweep configs/sweeps/bus_engine_bootstrap.yaml
base: ../bus_engine_mle.yaml
seeds: 200
set:
  - data.path=data/bus_engine_panel.csv   # relative to the base config
  - data.resample=true
  - counterfactuals.parameter=null
  - inference.methods=[hessian]
  - logging.progress=false
  - logging.tensorboard=false
