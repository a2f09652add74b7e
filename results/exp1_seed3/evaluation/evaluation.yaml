experiment: exp1
training_seed: 3
run_record: ../drs_run.yaml
checkpoint: ../checkpoint_000099
iteration: 1000
env_config:
  joint_acceleration_unit: per_step
  reward: velocity
  velocity_dims: xy
  target_velocity: 2.0
  lidar: old
  penalty: static
  terrain: rough
terrains:
- rough
- flat
episodes_per_terrain: 100
seeds: 1000..1099
policy: deterministic (the Gaussian's mean)
evaluated: '2026-12-24T19:30:07'
