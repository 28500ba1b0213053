# One training run: `undriven-train all` on the data volume, publishing the
# next version of the model into the checkpoints volume the replicas serve
# from (they pick it up on their next reload scan; the quality gate keeps a
# worse version out).
apiVersion: batch/v1
kind: Job
metadata:
  name: undriven-train-face
spec:
  backoffLimit: 1
  template:
    metadata:
      labels: {app: undriven-trainer}
    spec:
      restartPolicy: Never
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      containers:
        - name: train
          image: undriven:1
          command: [undriven-train]
          args: [all, --kind=face, --data=/data, --out=/srv/undriven/checkpoints, --model=face,
                 --head_from_body, --resume]
          resources:
            requests: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: checkpoints, mountPath: /srv/undriven/checkpoints}
            - {name: data, mountPath: /data, readOnly: true}
      volumes:
        - name: checkpoints
          persistentVolumeClaim: {claimName: undriven-checkpoints}
        - name: data
          persistentVolumeClaim: {claimName: undriven-data, readOnly: true}
