# Ray cluster-launcher config for byot_ray (AWS example). Launch from the repository root:
#   ray up cluster/ray-cluster.yaml          # start / update the cluster
#   ray dashboard cluster/ray-cluster.yaml   # port-forward the dashboard to 127.0.0.1:8265
#   ray down cluster/ray-cluster.yaml        # tear it down
# See cluster/README.md for submitting jobs and reaching MLflow.
#
# Lines marked EDIT are the ones you are expected to change. Other providers (GCP, Azure,
# vSphere, on-prem "local") use the same layout: swap `provider` and each `node_config`.
#
# Sizing (Atari-40, paper settings): one teacher per game runs 128 envs + PPO on CPU;
# the distiller receives every game's final batch (~115 MB each, ~4.6 GB per iteration
# in the Arrow codec of byot_ray/runtime/codec.py) and trains on one GPU.

cluster_name: byot-ray            # EDIT: unique per cluster in your account

max_workers: 12                   # EDIT: upper bound over all worker types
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
    min_workers: 0
    max_workers: 10               # EDIT: e.g. 40 games x teacher_cpus / CPUs per node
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
    min_workers: 0
    max_workers: 1
    resources: {CPU: 16, GPU: 1}  # EDIT: match the instance
    node_config:
      InstanceType: g5.4xlarge    # EDIT: one NVIDIA A10G; p4d/p5 for larger students
      ImageId: latest_dlami
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 200, VolumeType: gp3}

head_node_type: head

# The repository (run `ray up` from its root) is copied to every node.
file_mounts:
  ~/byot_ray: .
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
# MLflow tracking server on the head, also on 127.0.0.1 (port-forward, see README.md).
head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536;
    ray start --head --port=6379 --object-manager-port=8076
    --autoscaling-config=~/ray_bootstrap_config.yaml
    --dashboard-host=127.0.0.1
  - >-
    mkdir -p ~/mlruns &&
    (pgrep -f "mlflow server" >/dev/null ||
    nohup mlflow server --host 127.0.0.1 --port 5000
    --backend-store-uri sqlite:///$HOME/mlruns/mlflow.db
    --default-artifact-root $HOME/mlruns/artifacts > ~/mlflow.log 2>&1 &)

worker_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
