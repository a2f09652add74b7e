# A Ray cluster on Kubernetes with KubeRay (https://docs.ray.io/en/latest/cluster/kubernetes/):
#   kubectl apply -f docker/kuberay/raycluster.yaml
#   kubectl apply -f docker/kuberay/rayjob.yaml     # runs the PBT sweep on it
# Sized for PBT: 4 workers of 2 CPUs, a population of 8 (one CPU a member, as experiments/pbt.yaml
# sets). Results go to an object store (s3://...), whose credentials come from the secret
# drs-storage (AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY). tests/test_cluster_files.py checks
# the fields KubeRay's CRD requires.
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: drs
spec:
  rayVersion: "2.61.0"  # the version pinned in pyproject.toml
  headGroupSpec:
    rayStartParams:
      dashboard-host: "0.0.0.0"
      num-cpus: "0"  # the head schedules; the workers train
    template:
      spec:
        containers:
          - name: ray-head
            image: drs-quadruped:0.1.0
            resources:
              requests: {cpu: "1", memory: 4Gi}
              limits: {cpu: "2", memory: 8Gi}
            envFrom:
              - secretRef: {name: drs-storage}
            ports:
              - {containerPort: 6379, name: gcs}
              - {containerPort: 8265, name: dashboard}
            volumeMounts:
              - {name: shm, mountPath: /dev/shm}
        volumes:
          - name: shm
            emptyDir: {medium: Memory, sizeLimit: 2Gi}
  workerGroupSpecs:
    - groupName: cpu
      replicas: 4
      minReplicas: 1
      maxReplicas: 8
      rayStartParams: {}
      template:
        spec:
          containers:
            - name: ray-worker
              image: drs-quadruped:0.1.0
              resources:
                requests: {cpu: "2", memory: 8Gi}
                limits: {cpu: "2", memory: 8Gi}
              envFrom:
                - secretRef: {name: drs-storage}
              volumeMounts:
                - {name: shm, mountPath: /dev/shm}
          volumes:
            - name: shm
              emptyDir: {medium: Memory, sizeLimit: 4Gi}
