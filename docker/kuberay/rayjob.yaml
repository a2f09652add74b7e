# The PBT sweep as a Ray Job on the RayCluster of raycluster.yaml (kubectl apply -f ...).
# The job runs `drs run` on the head with the image's experiment files (/opt/drs/experiments) and
# writes to the object store; follow it with `kubectl logs -f job/drs-pbt` or Ray's dashboard.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: drs-pbt
spec:
  clusterSelector:
    ray.io/cluster: drs
  entrypoint: drs run /opt/drs/experiments/pbt.yaml --set num_samples=8 --storage s3://drs-runs/runs
  submissionMode: K8sJobMode
