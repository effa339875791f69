# KubeRay RayJob for byot_ray on Atari-40. Needs the KubeRay operator (>= 1.1) and, for
# the distiller, GPU nodes with the NVIDIA device plugin.
#   kubectl apply -f cluster/rayjob.yaml
#   kubectl get rayjob byot-atari40        # JOB STATUS / DEPLOYMENT STATUS
#   kubectl logs -f job/byot-atari40       # the driver's console output
# Lines marked EDIT are the ones you are expected to change. See cluster/README.md.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: byot-atari40
spec:
  # Checkpoints go to output_dir on the head: mount a PersistentVolumeClaim there (EDIT,
  # see headGroupSpec volumes) so that re-submitting this RayJob resumes the run.
  entrypoint: python -m byot_ray.main --config configs/atari40.yaml output_dir=/mnt/byot_runs
  # Code comes from working_dir (relative paths such as configs/ resolve inside it); the
  # dependencies come from the image. working_dir must be a URI the cluster can fetch.
  runtimeEnvYAML: |
    working_dir: "https://github.com/EDIT-ORG/byot_ray/archive/EDIT-COMMIT.zip"  # EDIT
    env_vars:
      MLFLOW_TRACKING_URI: "http://mlflow.mlflow.svc.cluster.local:5000"  # EDIT
      PYTHONUNBUFFERED: "1"
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 3600
  rayClusterSpec:
    rayVersion: "2.61.0"            # EDIT: the Ray version in the image
    enableInTreeAutoscaling: true
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"               # the driver only; no teachers on the head
        # The operator submits the job through the head's dashboard port inside the
        # cluster; the Service stays ClusterIP (not exposed). Reach it from your
        # machine with kubectl port-forward, which binds 127.0.0.1.
        dashboard-host: "0.0.0.0"
      template:
        spec:
          containers:
            - name: ray-head
              # EDIT: an image with the project's dependencies, e.g. built
              # FROM rayproject/ray:2.61.0-py311-gpu with `pip install .` of this repo.
              image: EDIT-REGISTRY/byot-ray:latest
              ports:
                - {containerPort: 6379, name: gcs}
                - {containerPort: 8265, name: dashboard}
                - {containerPort: 10001, name: client}
              resources:
                requests: {cpu: "4", memory: 16Gi}
                limits: {cpu: "4", memory: 16Gi}
    workerGroupSpecs:
      # Teachers: per-game PPO fine-tuners on CPU.
      - groupName: cpu-teachers
        replicas: 4
        minReplicas: 0
        maxReplicas: 10             # EDIT
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: EDIT-REGISTRY/byot-ray:latest
                resources:
                  requests: {cpu: "32", memory: 64Gi}
                  limits: {cpu: "32", memory: 64Gi}
      # Distiller: one GPU.
      - groupName: gpu-distiller
        replicas: 1
        minReplicas: 0
        maxReplicas: 1
        rayStartParams: {}
        template:
          spec:
            # tolerations:             # EDIT: if your GPU nodes are tainted
            #   - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
            containers:
              - name: ray-worker
                image: EDIT-REGISTRY/byot-ray:latest
                resources:
                  requests: {cpu: "8", memory: 64Gi, nvidia.com/gpu: "1"}
                  limits: {cpu: "8", memory: 64Gi, nvidia.com/gpu: "1"}
