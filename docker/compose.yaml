# A Ray cluster from docker/Dockerfile: one head, N workers, TensorBoard, one shared
# runs volume. From the repository root:
#   docker compose -f docker/compose.yaml up -d --build --scale worker=2
#   docker compose -f docker/compose.yaml exec head \
#     drs run experiments/thesis.yaml --only exp6 --address head:6379 --storage /runs
# TensorBoard: http://localhost:6006. See docker/README.md.
name: drs

x-node: &node
  image: drs-quadruped:0.1.0
  build:
    context: ..
    dockerfile: docker/Dockerfile
  entrypoint: ["ray"]
  shm_size: 2gb  # Ray's object store lives in /dev/shm
  volumes:
    - runs:/runs
  environment:
    OMP_NUM_THREADS: "1"
    MKL_NUM_THREADS: "1"

services:
  head:
    <<: *node
    command:
      - start
      - --head
      - --port=6379
      - --num-cpus=${HEAD_CPUS:-2}
      - --dashboard-host=0.0.0.0
      - --block
    ports:
      - "8265:8265"  # Ray dashboard

  worker:
    <<: *node
    command:
      - start
      - --address=head:6379
      - --num-cpus=${WORKER_CPUS:-2}
      - --block
    depends_on:
      - head

  tensorboard:
    image: drs-quadruped:0.1.0
    entrypoint: ["tensorboard"]
    command: ["--logdir", "/runs", "--host", "0.0.0.0", "--port", "6006"]
    volumes:
      - runs:/runs:ro
    ports:
      - "6006:6006"
    depends_on:
      - head

volumes:
  runs:
