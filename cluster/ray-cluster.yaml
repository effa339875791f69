# Ray cluster-launcher config for byot_ray (AWS example). Launch from the repository root:
#   ray up cluster/ray-cluster.yaml          # start / update the cluster
#   ray dashboard cluster/ray-cluster.yaml   # port-forward the dashboard to 127.0.0.1:8265
#   ray down cluster/ray-cluster.yaml        # tear it down
# See cluster/README.md for submitting jobs and reaching MLflow.
#
# Lines marked EDIT are the ones you are expected to change. Other providers (GCP, Azure,
# vSphere, on-prem "local") use the same layout: swap `provider` and each `node_config`.
#
# Token authentication (on): make the token once on the machine you run `ray up` from,
#   ray get-auth-token --generate     # writes a random token to ~/.ray/auth_token
#   chmod 600 ~/.ray/auth_token       # rsync keeps the mode on the nodes' copies
# `file_mounts` below copies that file to ~/.ray/auth_token on every node, and every
# `ray start` runs with RAY_AUTH_MODE=token. Submit with the same file (or RAY_AUTH_TOKEN)
# and RAY_AUTH_MODE=token on your machine. The token itself is never written in this file.
#
# Sizing (Atari-40, configs/atari40.yaml; see "Sizing Atari-40" in cluster/README.md): the
# cluster starts whole (min_workers = max_workers) because byot_ray plans its placement
# once, from the nodes alive when the job starts. On 10 x 32-CPU teacher nodes + this GPU
# node, plan_resources gives each of the 40 teachers 8 CPUs (4 a node) and the distiller
# the GPU; every game's final batch (~117 MB, ~4.7 GB per iteration in the Arrow schema of
# byot_ray/batches/schema.py) lands in the GPU node's object store (8 GB, see
# worker_start_ray_commands). tests/test_cluster_files.py checks these numbers.
#
# Submit (cluster/README.md): ray job submit --address http://127.0.0.1:8265 --working-dir . \
#   -- python -m byot_ray.main --config configs/atari40.yaml

cluster_name: byot-ray            # EDIT: unique per cluster in your account

# Ray's token auth on every node (Ray >= 2.61 launcher key: `ray up` also exports
# RAY_AUTH_MODE=token in every node's start commands, which set it themselves too).
auth_mode: token

max_workers: 11                   # EDIT: upper bound over all worker types (10 + 1)
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-west-2               # EDIT
  availability_zone: us-west-2a,us-west-2b   # EDIT
  cache_stopped_nodes: false      # terminate, do not stop, idle workers

auth:
  ssh_user: ubuntu
  # ssh_private_key: ~/.ssh/my-key.pem   # EDIT: to use your own key pair (also set
  #                                      # KeyName in each node_config)

available_node_types:
  # Head: GCS, dashboard, the byot_ray driver and the MLflow server. No Ray workloads
  # (CPU: 0) so teachers and the distiller never compete with the driver.
  head:
    resources: {CPU: 0}
    node_config:
      InstanceType: m6i.2xlarge   # EDIT
      ImageId: latest_dlami       # Ray fills in the AWS Deep Learning AMI of the region;
                                  # EDIT to a fixed AMI id for reproducible clusters
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 200, VolumeType: gp3}

  # Teachers: per-game PPO fine-tuners, CPU only.
  cpu_teacher:
    min_workers: 10               # EDIT together: the plan uses the nodes alive at start
    max_workers: 10               # EDIT: 40 teachers / teachers per node (4 at 8 CPUs each)
    resources: {CPU: 32}          # EDIT: match the instance's vCPUs
    node_config:
      InstanceType: c6i.8xlarge   # EDIT
      ImageId: latest_dlami
      # InstanceMarketOptions: {MarketType: spot}   # EDIT: spot teachers (the run
      #                                             # resumes from checkpoints)
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 100, VolumeType: gp3}

  # Distiller: the student network, one GPU.
  gpu_distiller:
    min_workers: 1
    max_workers: 1
    resources: {CPU: 16, GPU: 1}  # EDIT: match the instance
    node_config:
      InstanceType: g5.4xlarge    # EDIT: one NVIDIA A10G; p4d/p5 for larger students
      ImageId: latest_dlami
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 200, VolumeType: gp3}

head_node_type: head

# The repository (run `ray up` from its root) is copied to every node, and so is your Ray
# auth token file (make it first: `ray get-auth-token --generate`, see the header).
file_mounts:
  ~/byot_ray: .
  ~/.ray/auth_token: ~/.ray/auth_token
rsync_exclude:
  - "**/.git"
  - "**/.git/**"
  - ".venv"
  - "mlruns"
  - "runs"
  - "**/__pycache__"

initialization_commands: []

# Run on every node. The Ray version on the cluster must equal the one you submit from
# (`ray --version` locally): EDIT the pin below together with pyproject.toml.
setup_commands:
  - python3 -m pip install -q --upgrade pip
  - python3 -m pip install -q "ray[default,data,rllib]==2.61.0"
  - python3 -m pip install -q -e ~/byot_ray   # the project and its dependencies

head_setup_commands:
  - python3 -m pip install -q "boto3>=1.26"   # for the autoscaler

worker_setup_commands: []

# Dashboard on 127.0.0.1 only: reach it with `ray dashboard cluster/ray-cluster.yaml`.
# MLflow tracking server on the head, also on 127.0.0.1 (port-forward, see README.md); it
# needs no Ray token. Jobs' drivers run on the head and inherit RAY_AUTH_MODE=token and
# ~/.ray/auth_token from the Ray started here.
head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    RAY_AUTH_MODE=token ray start --head --port=6379 --object-manager-port=8076
    --autoscaling-config=~/ray_bootstrap_config.yaml
    --dashboard-host=127.0.0.1
  - >-
    mkdir -p ~/mlruns &&
    (pgrep -f "mlflow server" >/dev/null ||
    nohup mlflow server --host 127.0.0.1 --port 5000
    --backend-store-uri sqlite:///$HOME/mlruns/mlflow.db
    --default-artifact-root $HOME/mlruns/artifacts > ~/mlflow.log 2>&1 &)

# Object store 8 GB on every worker: the distiller's node receives all 40 final batches
# at once (~4.7 GB); teacher nodes hold their own 4 (~0.5 GB). EDIT with the plan.
worker_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    RAY_AUTH_MODE=token ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
    --object-store-memory=8000000000
