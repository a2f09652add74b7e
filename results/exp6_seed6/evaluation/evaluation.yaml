experiment: exp6
training_seed: 6
run_record: ../drs_run.yaml
checkpoint: ../checkpoint_000099
iteration: 1000
env_config:
  joint_acceleration_unit: per_step
  reward: velocity
  velocity_dims: x
  target_velocity: 4.0
  lidar: new
  penalty: drs
  terrain: rough
terrains:
- rough
- flat
episodes_per_terrain: 100
seeds: 1000..1099
policy: deterministic (the Gaussian's mean)
evaluated: '2026-12-24T17:51:59'
