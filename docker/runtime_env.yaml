# What a Ray Job needs on nodes that do not run the project's image: the code (the
# repository, shipped by Ray as the job's working directory) and the packages pinned in
# pyproject.toml (tests/test_cluster_files.py keeps the two lists equal), torch from its
# CPU index. From the repository root:
#   ray job submit --address http://HEAD:8265 --runtime-env docker/runtime_env.yaml \
#     -- python -m analysis.cli run experiments/pbt.yaml --storage s3://your-bucket/runs
# (`drs` is the same command; it is on PATH only where the project is installed.)
working_dir: .
# Ray gives a runtime env 10 minutes to be set up, then tries again from the start; where a
# node lacks the packages, installing the pip list took longer than that here (2 shared
# cores; docker/README.md).
config:
  setup_timeout_seconds: 1800
excludes: [runs/, .venv/, .git/, docker/wheels/, "*.mp4"]
pip:
  packages:
    - numpy==2.4.6
    - gymnasium==1.2.2
    - pymunk==7.4.0
    - pygame==2.6.1
    - imageio==2.38.2
    - imageio-ffmpeg==0.8.2
    - pillow==13.0.0
    - ray[rllib,tune]==2.61.0
    - torch==2.13.0
    - pyyaml==6.0.4
    - tensorboard==2.21.0
    - pandas==3.1.2
    - matplotlib==3.11.2
    - scipy==1.17.1
    - jinja2==3.1.6
    - jax==0.10.2
    - jaxlib==0.10.2
  pip_install_options: [--extra-index-url, https://download.pytorch.org/whl/cpu]
