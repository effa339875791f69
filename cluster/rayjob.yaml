# KubeRay RayJob for byot_ray on Atari-40. Needs the KubeRay operator >= 1.6.0 (the
# `authOptions.secretName` field below; `authOptions.mode: token` alone came in 1.5.1) and,
# for the distiller, GPU nodes with the NVIDIA device plugin.
#
# Token authentication (on): make the Secret holding the Ray token first, in the RayJob's
# namespace, from a token file (the token stays out of this file and your shell history):
#   ray get-auth-token --generate     # writes a random token to ~/.ray/auth_token
#   kubectl create secret generic byot-ray-auth --from-file=auth_token=$HOME/.ray/auth_token
# KubeRay then sets RAY_AUTH_MODE=token and RAY_AUTH_TOKEN (a secretKeyRef to that Secret's
# `auth_token` key) on every Ray container, the autoscaler and the job submitter.
#
#   kubectl apply -f cluster/rayjob.yaml
#   kubectl get rayjob byot-atari40        # JOB STATUS / DEPLOYMENT STATUS
#   kubectl logs -f job/byot-atari40       # the driver's console output
# Lines marked EDIT are the ones you are expected to change. See cluster/README.md.
#
# Sizing ("Sizing Atari-40" in cluster/README.md; tests/test_cluster_files.py checks it):
# byot_ray plans its placement once, from the pods alive when the job starts, so the
# groups start whole (replicas = minReplicas = maxReplicas). On 10 x 32-CPU teacher pods +
# the GPU pod, plan_resources gives each of the 40 teachers 8 CPUs (4 a pod) and the
# distiller the GPU, whose pod receives all 40 final batches (~4.7 GB) into an 8 GB
# object store.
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
    rayVersion: "2.61.0"            # EDIT: the Ray version in the image (token auth: >= 2.52)
    # Ray token auth (KubeRay >= 1.6.0 for secretName). Without secretName (KubeRay
    # >= 1.5.1) the operator makes a Secret with a random token itself, named after the
    # RayCluster it creates for this job (see cluster/README.md to read it).
    authOptions:
      mode: token
      secretName: byot-ray-auth     # EDIT: the Secret made above (key `auth_token`)
    enableInTreeAutoscaling: true
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"               # the driver only; no teachers on the head
        # The operator submits the job through the head's dashboard port inside the
        # cluster, so it listens on all pod interfaces - only together with authOptions
        # token auth above. The Service stays ClusterIP (not exposed); reach it from your
        # machine with kubectl port-forward, which binds 127.0.0.1.
        dashboard-host: "0.0.0.0"
      template:
        spec:
          containers:
            - name: ray-head
              # EDIT: an image with the project's dependencies, e.g. built
              # FROM rayproject/ray:2.61.0-py311-gpu with `pip install .` of this repo;
              # keep its Ray version in the tag.
              image: EDIT-REGISTRY/byot-ray:ray-2.61.0
              ports:
                - {containerPort: 6379, name: gcs}
                - {containerPort: 8265, name: dashboard}
                - {containerPort: 10001, name: client}
              resources:
                requests: {cpu: "4", memory: 16Gi}
                limits: {cpu: "4", memory: 16Gi}
    workerGroupSpecs:
      # Teachers: per-game PPO fine-tuners on CPU; 4 per pod at 8 CPUs each.
      - groupName: cpu-teachers
        replicas: 10                # EDIT together: 40 teachers / teachers per pod
        minReplicas: 10
        maxReplicas: 10
        rayStartParams:
          object-store-memory: "2000000000"   # its 4 teachers' final batches, ~0.5 GB
        template:
          spec:
            containers:
              - name: ray-worker
                image: EDIT-REGISTRY/byot-ray:ray-2.61.0
                resources:
                  requests: {cpu: "32", memory: 64Gi}
                  limits: {cpu: "32", memory: 64Gi}
                volumeMounts:
                  - {name: dshm, mountPath: /dev/shm}
            volumes:             # the object store lives in /dev/shm (64 MB by default)
              - name: dshm
                emptyDir: {medium: Memory, sizeLimit: 2Gi}
      # Distiller: one GPU; receives all 40 final batches each iteration.
      - groupName: gpu-distiller
        replicas: 1
        minReplicas: 1
        maxReplicas: 1
        rayStartParams:
          object-store-memory: "8000000000"   # 40 final batches, ~4.7 GB
        template:
          spec:
            # tolerations:             # EDIT: if your GPU nodes are tainted
            #   - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
            containers:
              - name: ray-worker
                image: EDIT-REGISTRY/byot-ray:ray-2.61.0
                resources:
                  requests: {cpu: "8", memory: 64Gi, nvidia.com/gpu: "1"}
                  limits: {cpu: "8", memory: 64Gi, nvidia.com/gpu: "1"}
                volumeMounts:
                  - {name: dshm, mountPath: /dev/shm}
            volumes:
              - name: dshm
                emptyDir: {medium: Memory, sizeLimit: 8Gi}
