# The gRPC proxy in front of the replicas: nginx with deploy/nginx/undriven.conf
# (consistent hash on x-undriven-session-key), TLS for clients here, plain
# HTTP/2 to the pods inside the cluster. nginx >= 1.27.3 (the `resolve`
# parameter in open-source nginx) re-resolves the pods' names, so pods that
# the HPA adds or a restart moves are picked up; Debian bookworm's 1.22 (the
# local cluster) cannot, hence the upstream image here.
apiVersion: v1
kind: ConfigMap
metadata:
  name: undriven-proxy
data:
  nginx.conf: |
    worker_processes auto;
    events { worker_connections 16384; }
    http {
      access_log off;
      resolver kube-dns.kube-system.svc.cluster.local valid=5s;
      map $http_x_undriven_session_key $undriven_route {
        ""      $request_id;
        default $http_x_undriven_session_key;
      }
      upstream undriven_replicas {
        zone undriven_replicas 64k;
        hash $undriven_route consistent;
        # The StatefulSet's pods up to the HPA's maxReplicas (hpa.yaml).
        server undriven-0.undriven.default.svc.cluster.local:50051 resolve max_fails=1 fail_timeout=5s;
        server undriven-1.undriven.default.svc.cluster.local:50051 resolve max_fails=1 fail_timeout=5s;
        server undriven-2.undriven.default.svc.cluster.local:50051 resolve max_fails=1 fail_timeout=5s;
        server undriven-3.undriven.default.svc.cluster.local:50051 resolve max_fails=1 fail_timeout=5s;
        server undriven-4.undriven.default.svc.cluster.local:50051 resolve max_fails=1 fail_timeout=5s;
        server undriven-5.undriven.default.svc.cluster.local:50051 resolve max_fails=1 fail_timeout=5s;
        server undriven-6.undriven.default.svc.cluster.local:50051 resolve max_fails=1 fail_timeout=5s;
        server undriven-7.undriven.default.svc.cluster.local:50051 resolve max_fails=1 fail_timeout=5s;
        keepalive 64;
      }
      server {
        listen 50051 ssl http2;
        ssl_certificate /etc/undriven/tls/tls.crt;
        ssl_certificate_key /etc/undriven/tls/tls.key;
        grpc_read_timeout 24h;
        grpc_send_timeout 24h;
        client_body_timeout 24h;
        client_max_body_size 64m;
        grpc_socket_keepalive on;
        grpc_connect_timeout 2s;
        grpc_next_upstream error timeout;
        grpc_next_upstream_tries 3;
        location /undriven.v1.AdminService/ { return 403; }
        location / { grpc_pass grpc://undriven_replicas; }
      }
      server {
        listen 8081;                       # the proxy's own liveness
        location /healthz { return 200 "ok\n"; }
      }
    }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: undriven-proxy
  labels: {app: undriven-proxy}
spec:
  replicas: 2
  selector:
    matchLabels: {app: undriven-proxy}
  template:
    metadata:
      labels: {app: undriven-proxy}
    spec:
      containers:
        - name: nginx
          image: nginx:1.28-bookworm
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: health, containerPort: 8081}
          readinessProbe:
            httpGet: {path: /healthz, port: health}
          livenessProbe:
            httpGet: {path: /healthz, port: health}
          resources:
            requests: {cpu: 500m, memory: 128Mi}
          volumeMounts:
            - {name: config, mountPath: /etc/nginx/nginx.conf, subPath: nginx.conf, readOnly: true}
            - {name: tls, mountPath: /etc/undriven/tls, readOnly: true}
      volumes:
        - name: config
          configMap: {name: undriven-proxy}
        - name: tls
          secret: {secretName: undriven-tls}
---
apiVersion: v1
kind: Service
metadata:
  name: undriven-proxy
spec:
  type: LoadBalancer
  selector: {app: undriven-proxy}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: undriven-proxy
spec:
  minAvailable: 1
  selector:
    matchLabels: {app: undriven-proxy}
