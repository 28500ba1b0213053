# Scale on sessions per pod. The metric comes from the pods' own Prometheus
# endpoint through prometheus-adapter, with a rule such as:
#   - seriesQuery: 'undriven_sessions_active{namespace!="",pod!=""}'
#     resources: {overrides: {namespace: {resource: namespace}, pod: {resource: pod}}}
#     name: {matches: "undriven_sessions_active", as: "undriven_sessions"}
#     metricsQuery: 'sum(<<.Series>>{<<.LabelMatchers>>}) by (<<.GroupBy>>)'
# New pods serve new sessions; existing ones stay where they are (consistent
# hash: only keys of a new pod's arcs move, and those are new sessions). The
# proxy lists pods up to maxReplicas (proxy.yaml).
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: undriven
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: StatefulSet, name: undriven}
  minReplicas: 3
  maxReplicas: 8
  metrics:
    - type: Pods
      pods:
        metric: {name: undriven_sessions}
        target: {type: AverageValue, averageValue: "1500"}
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 600   # a scale-down drains a pod: do it rarely
