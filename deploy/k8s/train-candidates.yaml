# `undriven-train all --candidates=4` over four pods instead of one machine:
# an indexed Job trains candidate I (seed --seed + I - 1) in pod I, into the
# shared checkpoints volume (<out>/.train-face/candidate-I); the select Job
# then scores the finished candidates on held-out training takes and
# publishes the best as the next version of `face` — the same result as one
# machine running `all --candidates=4`. Each candidate's folder is locked
# while it trains: a select pod that starts early waits for the candidates
# still training (and trains any that no pod has started). Apply the
# candidates first, then the select Job:
#   kubectl apply -f train-candidates.yaml   (both Jobs; select waits on the locks)
# The flags of both Jobs must be the same apart from --candidate / --resume.
apiVersion: batch/v1
kind: Job
metadata:
  name: undriven-train-face-candidates
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 2
  template:
    metadata:
      labels: {app: undriven-trainer}
    spec:
      restartPolicy: Never
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      containers:
        - name: train
          image: undriven:1
          # JOB_COMPLETION_INDEX is 0-based; candidates are 1-based.
          command: [/bin/sh, -c]
          args:
            - exec undriven-train all --kind=face --data=/data --out=/srv/undriven/checkpoints
              --model=face --head_from_body --candidates=4 --candidate=$((JOB_COMPLETION_INDEX + 1))
              --resume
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
---
apiVersion: batch/v1
kind: Job
metadata:
  name: undriven-train-face-select
spec:
  backoffLimit: 1
  template:
    metadata:
      labels: {app: undriven-trainer}
    spec:
      restartPolicy: Never
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      containers:
        - name: select
          image: undriven:1
          command: [undriven-train]
          args: [all, --kind=face, --data=/data, --out=/srv/undriven/checkpoints, --model=face,
                 --head_from_body, --candidates=4, --resume]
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
