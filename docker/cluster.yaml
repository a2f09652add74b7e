# A Ray cluster of machines you already have, for the Ray cluster launcher:
#   ray up docker/cluster.yaml            # starts the head and the workers (over ssh, in docker)
#   ray attach docker/cluster.yaml        # a shell on the head, in the container
#   ray exec docker/cluster.yaml 'drs run experiments/pbt.yaml --storage /shared/runs --set num_samples=8'
#   ray down docker/cluster.yaml
# Every node runs the project's image (docker/Dockerfile, built and loaded on each machine or
# pulled from your registry) with the shared results directory mounted at /shared/runs.
# tests/test_cluster_files.py checks this file against the schema Ray ships.
cluster_name: drs
max_workers: 2

provider:
  type: local
  head_ip: 10.0.0.1  # your machines: the head, then the workers
  worker_ips: [10.0.0.2, 10.0.0.3]

auth:
  ssh_user: ubuntu
  # ssh_private_key: ~/.ssh/id_ed25519

docker:
  image: drs-quadruped:0.1.0
  container_name: drs
  pull_before_run: false  # true where the image comes from a registry
  run_options:
    - --entrypoint ""  # the image's entrypoint is drs; the launcher runs its own commands
    - --shm-size=4g  # Ray's object store lives in /dev/shm
    - -v /shared/runs:/shared/runs  # the same directory on every node (NFS, ...): --storage

# The image has the project and its pinned dependencies: nothing to install on the nodes.
setup_commands: []

head_start_ray_commands:
  - ray stop
  - ray start --head --port=6379 --dashboard-host=0.0.0.0 --autoscaling-config=~/ray_bootstrap_config.yaml

worker_start_ray_commands:
  - ray stop
  - ray start --address=$RAY_HEAD_IP:6379

# In a cloud instead (AWS here), replace `provider` and `auth` and add node types, e.g.:
# provider: {type: aws, region: eu-west-1}
# available_node_types:
#   head: {node_config: {InstanceType: m6i.xlarge}, resources: {}}
#   worker: {node_config: {InstanceType: c6i.4xlarge}, min_workers: 0, max_workers: 4, resources: {}}
# head_node_type: head
# and give --storage s3://your-bucket/runs (the nodes' instance role needs write access).
