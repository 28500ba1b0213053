# Undriven replicas on Kubernetes: a StatefulSet (stable pod names for the
# proxy's consistent hash: undriven-0.undriven, undriven-1.undriven, ...)
# behind a headless Service, with the nginx proxy (proxy.yaml) in front.
#
# Sizing (benchmarks/RESULTS.md, this 2-core machine): 2,000 paced sessions
# at 30 fps cost 17.9 us of server CPU per frame = 1.07 cores; a 600 s soak
# with ~20 sessions held 66-81 MB RSS. Requests below are for ~1,500
# sessions a pod; the HPA (hpa.yaml) adds pods past that.
#
# Draining: SIGTERM sets NOT_SERVING (the readiness probe fails, the proxy's
# passive checks take the pod out), streams live on for --drain_seconds, then
# end with UNAVAILABLE and the client library resumes them on another pod
# (client/resume.h). terminationGracePeriodSeconds covers drain + 1 s grace.
#
# Checkpoints: a read-only volume (models.yaml) the trainer Job publishes
# versioned folders into (<model>/<version>/model.ckpt); the server's hot
# reload picks new versions up without dropping sessions.
#
# Secrets, mounted as files (create them; no values are committed):
#   kubectl create secret generic undriven-api-keys --from-file=api_keys=keys.txt
#   kubectl create secret tls undriven-tls --cert=tls.crt --key=tls.key    (proxy.yaml)
apiVersion: v1
kind: Service
metadata:
  name: undriven
  labels: {app: undriven}
spec:
  clusterIP: None            # headless: DNS names per pod, for the proxy
  selector: {app: undriven}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
    - {name: metrics, port: 9464, targetPort: metrics}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: undriven
  labels: {app: undriven}
spec:
  serviceName: undriven
  replicas: 3
  podManagementPolicy: Parallel
  selector:
    matchLabels: {app: undriven}
  template:
    metadata:
      labels: {app: undriven}
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
    spec:
      terminationGracePeriodSeconds: 30
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      containers:
        # File descriptors: a pod has no RLIMIT_NOFILE field; the container
        # runtime's default applies (containerd and CRI-O: 1048576 hard). The
        # server raises its soft limit to the hard one at start and keeps 64
        # descriptors free of connections (server/accept_guard.h), so a burst
        # of connections cannot stop it accepting; undriven_fd_limit and
        # undriven_connections_refused_total show both.
        - name: undriven
          image: undriven:1
          args:
            - --host=0.0.0.0
            - --port=50051
            - --metrics_host=0.0.0.0
            - --metrics_port=9464
            - --admin_port=50053          # Reload on the pod's loopback only
            - --model_root=/srv/undriven/checkpoints
            - --models=face,body
            - --api_keys_file=/etc/undriven/keys/api_keys
            - --drain_seconds=20
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
          readinessProbe:
            grpc: {port: 50051}
            periodSeconds: 5
            failureThreshold: 1
          livenessProbe:
            grpc: {port: 50051}
            initialDelaySeconds: 20
            periodSeconds: 10
            failureThreshold: 6        # a draining pod is NOT_SERVING for 20 s: not a restart
          resources:
            requests: {cpu: "1", memory: 512Mi}
            limits: {memory: 2Gi}
          volumeMounts:
            - {name: checkpoints, mountPath: /srv/undriven/checkpoints, readOnly: true}
            - {name: api-keys, mountPath: /etc/undriven/keys, readOnly: true}
      volumes:
        - name: checkpoints
          persistentVolumeClaim: {claimName: undriven-checkpoints, readOnly: true}
        - name: api-keys
          secret: {secretName: undriven-api-keys}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: undriven
spec:
  maxUnavailable: 1            # one pod drains at a time; its sessions resume elsewhere
  selector:
    matchLabels: {app: undriven}
