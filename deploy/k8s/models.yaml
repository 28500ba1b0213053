# Checkpoints reach the pods on a shared volume: the trainer Job writes a new
# version folder (<model>/<version>/model.ckpt, written whole then renamed by
# undriven-train), the replicas mount it read-only and hot-reload it.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: undriven-checkpoints
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests: {storage: 5Gi}
---
# Training data (BVH / Live Link CSV takes), read by the trainer only.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: undriven-data
spec:
  accessModes: [ReadOnlyMany]
  resources:
    requests: {storage: 10Gi}
