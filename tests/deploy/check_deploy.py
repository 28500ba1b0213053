#!/usr/bin/env python3
"""Checks deploy/ without a cluster: the Kubernetes manifests, the Dockerfile,
the Grafana dashboard and the Prometheus config are what their consumers
need, and refer to things that exist (metrics the server exports, targets
CMake builds, files the image copies, volumes, ports, selectors).

usage: check_deploy.py REPO_ROOT     (exit 1 with every problem listed)
Runs a self-check first: broken manifests must be caught.
"""
import json
import os
import re
import sys

try:
    import yaml
except ImportError:
    print("SKIP: python3-yaml is not installed (deploy/install-deps.sh installs it)")
    sys.exit(77)

ROOT = sys.argv[1]

# Fields each kind must have (dotted paths from the object's root).
REQUIRED = {
    "Service": ["spec.ports", "spec.selector"],
    "StatefulSet": ["spec.serviceName", "spec.selector.matchLabels", "spec.template.metadata.labels",
                    "spec.template.spec.containers"],
    "Deployment": ["spec.selector.matchLabels", "spec.template.metadata.labels",
                   "spec.template.spec.containers"],
    "Job": ["spec.template.spec.containers", "spec.template.spec.restartPolicy"],
    "PodDisruptionBudget": ["spec.selector.matchLabels"],
    "HorizontalPodAutoscaler": ["spec.scaleTargetRef.kind", "spec.scaleTargetRef.name",
                                "spec.maxReplicas", "spec.metrics"],
    "PersistentVolumeClaim": ["spec.accessModes", "spec.resources.requests.storage"],
    "ConfigMap": ["data"],
}
API = {"Service": "v1", "ConfigMap": "v1", "PersistentVolumeClaim": "v1", "StatefulSet": "apps/v1",
       "Deployment": "apps/v1", "Job": "batch/v1", "PodDisruptionBudget": "policy/v1",
       "HorizontalPodAutoscaler": "autoscaling/v2"}


def get(obj, path):
    for part in path.split("."):
        if not isinstance(obj, dict) or part not in obj:
            return None
        obj = obj[part]
    return obj


def check_k8s(docs, problems):
    """docs: [(file, object)]. Appends problems."""
    by_kind = {}
    for f, o in docs:
        where = f"{f}: {o.get('kind', '?')} {get(o, 'metadata.name') or '?'}"
        for key in ("apiVersion", "kind"):
            if key not in o:
                problems.append(f"{where}: no {key}")
        if not get(o, "metadata.name"):
            problems.append(f"{where}: no metadata.name")
        kind = o.get("kind")
        if kind in API and o.get("apiVersion") != API[kind]:
            problems.append(f"{where}: apiVersion {o.get('apiVersion')}, want {API[kind]}")
        for path in REQUIRED.get(kind, []):
            if get(o, path) in (None, [], {}):
                problems.append(f"{where}: {path} is missing")
        by_kind.setdefault(kind, {})[get(o, "metadata.name")] = (f, o)
    workloads = {**by_kind.get("StatefulSet", {}), **by_kind.get("Deployment", {}),
                 **by_kind.get("Job", {})}
    for name, (f, o) in workloads.items():
        where = f"{f}: {o['kind']} {name}"
        labels = get(o, "spec.template.metadata.labels") or {}
        sel = get(o, "spec.selector.matchLabels") or {}
        if any(labels.get(k) != v for k, v in sel.items()):
            problems.append(f"{where}: selector {sel} does not match the pod labels {labels}")
        pod = get(o, "spec.template.spec") or {}
        volumes = {v.get("name"): v for v in pod.get("volumes", [])}
        for c in pod.get("containers", []):
            cw = f"{where}: container {c.get('name')}"
            if not c.get("name") or not c.get("image"):
                problems.append(f"{cw}: needs name and image")
            ports = {p.get("name") for p in c.get("ports", [])} | {p.get("containerPort") for p in c.get("ports", [])}
            for probe in ("readinessProbe", "livenessProbe"):
                p = c.get(probe)
                if p is None:
                    continue
                port = get(p, "grpc.port") or get(p, "httpGet.port") or get(p, "tcpSocket.port")
                if port not in ports:
                    problems.append(f"{cw}: {probe} port {port} is not a container port")
            for m in c.get("volumeMounts", []):
                if m.get("name") not in volumes:
                    problems.append(f"{cw}: volumeMount {m.get('name')} has no volume")
            args = " ".join(map(str, c.get("args", [])))
            drain = re.search(r"--drain_seconds=(\d+)", args)
            grace = pod.get("terminationGracePeriodSeconds", 30)
            if drain and grace <= int(drain.group(1)) + 1:
                problems.append(f"{cw}: terminationGracePeriodSeconds {grace} does not cover "
                                f"--drain_seconds={drain.group(1)} + 1 s")
        for v in volumes.values():
            claim = get(v, "persistentVolumeClaim.claimName")
            if claim and claim not in by_kind.get("PersistentVolumeClaim", {}):
                problems.append(f"{where}: volume {v['name']} claims {claim}, which no file defines")
            cm = get(v, "configMap.name")
            if cm and cm not in by_kind.get("ConfigMap", {}):
                problems.append(f"{where}: volume {v['name']} uses ConfigMap {cm}, which no file defines")
        if o["kind"] == "StatefulSet":
            svc = by_kind.get("Service", {}).get(get(o, "spec.serviceName"))
            if svc is None or get(svc[1], "spec.clusterIP") != "None":
                problems.append(f"{where}: serviceName must name a headless Service (clusterIP: None)")
    for name, (f, o) in by_kind.get("Service", {}).items():
        sel = get(o, "spec.selector") or {}
        matched = [w for w in workloads.values()
                   if all((get(w[1], "spec.template.metadata.labels") or {}).get(k) == v for k, v in sel.items())]
        if not matched:
            problems.append(f"{f}: Service {name}: selector {sel} matches no workload")
            continue
        names = set()
        for w in matched:
            for c in get(w[1], "spec.template.spec.containers") or []:
                names |= {p.get("name") for p in c.get("ports", [])} | {p.get("containerPort") for p in c.get("ports", [])}
        for p in get(o, "spec.ports") or []:
            if p.get("targetPort", p.get("port")) not in names:
                problems.append(f"{f}: Service {name}: targetPort {p.get('targetPort')} is not a container port")
    for kind in ("PodDisruptionBudget",):
        for name, (f, o) in by_kind.get(kind, {}).items():
            sel = get(o, "spec.selector.matchLabels") or {}
            if not any(all((get(w[1], "spec.template.metadata.labels") or {}).get(k) == v for k, v in sel.items())
                       for w in workloads.values()):
                problems.append(f"{f}: {kind} {name}: selector {sel} matches no workload")
    for name, (f, o) in by_kind.get("HorizontalPodAutoscaler", {}).items():
        ref = get(o, "spec.scaleTargetRef") or {}
        if ref.get("name") not in by_kind.get(ref.get("kind"), {}):
            problems.append(f"{f}: HPA {name}: scales {ref.get('kind')} {ref.get('name')}, which no file defines")


def check_candidate_jobs(docs, problems):
    """An indexed Job that trains candidates (`all --candidate=...`): as many
    completions as --candidates, the pod's index in --candidate, and a select
    Job in the same file with the same flags but --candidate, plus --resume."""
    def flags(o):
        c = get(o, "spec.template.spec.containers")[0]
        words = " ".join(c.get("command", []) + c.get("args", [])).split()
        return [w for w in words if w.startswith("--")]
    for f, o in docs:
        if o.get("kind") != "Job" or get(o, "spec.completionMode") != "Indexed":
            continue
        name = get(o, "metadata.name")
        fl = flags(o)
        cand = [w for w in fl if w.startswith("--candidates=")]
        if not cand or int(cand[0].split("=")[1]) != get(o, "spec.completions"):
            problems.append(f"{f}: Job {name}: --candidates must equal spec.completions")
        if not any(w.startswith("--candidate=") and "JOB_COMPLETION_INDEX" in w for w in fl):
            problems.append(f"{f}: Job {name}: --candidate must come from JOB_COMPLETION_INDEX")
        mine = sorted(w for w in fl if not w.startswith("--candidate=") and w != "--resume")
        selects = [g for g, x in docs if g == f and x is not o and x.get("kind") == "Job"
                   and sorted(w for w in flags(x) if w != "--resume") == mine and "--resume" in flags(x)]
        if not selects:
            problems.append(f"{f}: Job {name}: no select Job with the same flags and --resume")


def metric_names(root):
    text = open(os.path.join(root, "server", "metrics.cc")).read()
    return set(re.findall(r'"(undriven_[a-z_]+)"', text))


def check_grafana(path, names, problems):
    dash = json.load(open(path))
    if not dash.get("panels"):
        problems.append(f"{path}: no panels")
    for p in dash.get("panels", []):
        for t in p.get("targets", []):
            expr = t.get("expr", "")
            if not expr:
                problems.append(f"{path}: panel '{p.get('title')}' has a target without expr")
            for m in re.findall(r"undriven_[a-z_]+", expr):
                base = re.sub(r"_(bucket|sum|count)$", "", m)
                if m not in names and base not in names:
                    problems.append(f"{path}: panel '{p.get('title')}' uses {m}, which the server does not export")


def check_dockerfile(path, root, problems):
    cmake = ""
    for d, _, files in os.walk(root):
        if "/build" in d or "node_modules" in d or "/." in d:
            continue
        for f in files:
            if f == "CMakeLists.txt":
                cmake += open(os.path.join(d, f)).read()
    targets = set(re.findall(r"(?:undriven_binary|add_executable)\(([\w-]+)", cmake))
    text = open(path).read().replace("\\\n", " ")
    for line in text.splitlines():
        w = line.split()
        if not w:
            continue
        if w[0] == "COPY" and not any(x.startswith("--from") for x in w):
            for src in w[1:-1]:
                if not os.path.exists(os.path.join(root, src)):
                    problems.append(f"{path}: COPY {src}: no such file in the repository")
        for t in re.findall(r"--target ([\w\- ]+)", line):
            for name in t.split():
                if name.startswith("-") or name in ("&&",):
                    break
                if name not in targets:
                    problems.append(f"{path}: --target {name} is not a CMake target")
    for must in ("USER", "HEALTHCHECK", "ENTRYPOINT"):
        if not re.search(rf"^{must}\b", text, re.M):
            problems.append(f"{path}: no {must}")
    # The run stage (after the last FROM) needs the shared libraries of what
    # the build stage linked (the image did not start without
    # libprometheus-cpp-pull).
    stages = re.split(r"^FROM ", text, flags=re.M)
    if len(stages) >= 3:
        build, run = stages[-2], stages[-1]
        runtime = {"libgrpc++-dev": ["libgrpc++1.51", "libgrpc29"], "libprotobuf-dev": ["libprotobuf32"],
                   "libabsl-dev": ["libabsl20220623"],
                   "prometheus-cpp-dev": ["libprometheus-cpp-core1.0", "libprometheus-cpp-pull1.0"],
                   "libcivetweb-dev": ["libcivetweb1"], "zlib1g-dev": ["zlib1g"]}
        for dev, libs in runtime.items():
            if re.search(rf"(?<![\w+-]){re.escape(dev)}(?![\w+-])", build):
                for lib in libs:
                    if not re.search(rf"(?<![\w+-]){re.escape(lib)}(?![\w+-])", run):
                        problems.append(f"{path}: the run stage lacks {lib} (the build stage links {dev})")


def check_unit(path, problems):
    """The systemd unit: descriptors for its connections, and safe defaults: a
    non-loopback --host only with TLS and API keys, the admin port on loopback."""
    text = open(path).read()
    start = [l for l in text.split("[Service]", 1)[-1].splitlines()]
    exec_line, cont = "", False
    for l in start:
        if l.startswith("ExecStart=") or cont:
            exec_line += " " + l.rstrip("\\")
            cont = l.rstrip().endswith("\\")
    args = dict(a.split("=", 1) for a in exec_line.split() if a.startswith("--") and "=" in a)
    limit = re.search(r"^LimitNOFILE=(\d+)", text, re.M)
    if not limit or int(limit.group(1)) < 4096:
        problems.append(f"{path}: LimitNOFILE must be set (>= 4096): systemd's 1024 is a few hundred clients")
    host = args.get("--host", "127.0.0.1")
    if not host.startswith("127.") and not ("--tls_cert" in args and "--api_keys_file" in args):
        problems.append(f"{path}: --host={host} without --tls_cert and --api_keys_file")
    if not args.get("--admin_host", "127.0.0.1").startswith("127.") and "--api_keys_file" not in args:
        problems.append(f"{path}: a non-loopback --admin_host without API keys")


def self_check():
    """The checks must catch what they claim to."""
    bad = [("t.yaml", {"apiVersion": "apps/v1", "kind": "Deployment", "metadata": {"name": "d"},
                       "spec": {"selector": {"matchLabels": {"app": "x"}},
                                "template": {"metadata": {"labels": {"app": "y"}},
                                             "spec": {"containers": [{"name": "c", "image": "i",
                                                                      "readinessProbe": {"grpc": {"port": 1}},
                                                                      "volumeMounts": [{"name": "v"}]}]}}}}),
           ("t.yaml", {"apiVersion": "v1", "kind": "Service", "metadata": {"name": "s"},
                       "spec": {"selector": {"app": "z"}, "ports": [{"port": 1}]}})]
    problems = []
    check_k8s(bad, problems)
    want = ["does not match the pod labels", "is not a container port", "has no volume", "matches no workload"]
    missing = [w for w in want if not any(w in p for p in problems)]
    assert not missing, f"self-check: the manifest checks miss {missing}: {problems}"


def main():
    self_check()
    problems = []
    docs = []
    kdir = os.path.join(ROOT, "deploy", "k8s")
    for f in sorted(os.listdir(kdir)):
        if f.endswith((".yaml", ".yml")):
            for o in yaml.safe_load_all(open(os.path.join(kdir, f))):
                if o is not None:
                    docs.append((f, o))
    check_k8s(docs, problems)
    check_candidate_jobs(docs, problems)
    check_grafana(os.path.join(ROOT, "deploy", "grafana", "undriven.json"), metric_names(ROOT), problems)
    check_dockerfile(os.path.join(ROOT, "deploy", "docker", "Dockerfile"), ROOT, problems)
    check_unit(os.path.join(ROOT, "deploy", "undriven-server.service"), problems)
    prom = yaml.safe_load(open(os.path.join(ROOT, "deploy", "prometheus.yml")))
    jobs = [j.get("job_name") for j in prom.get("scrape_configs", [])]
    if not jobs or None in jobs:
        problems.append("deploy/prometheus.yml: every scrape config needs a job_name")
    if problems:
        print("\n".join(problems))
        return 1
    kinds = sorted({o["kind"] for _, o in docs})
    print(f"ok: {len(docs)} Kubernetes objects ({', '.join(kinds)}), the Grafana dashboard, "
          f"the Dockerfile, the systemd unit and {len(jobs)} Prometheus jobs check out")
    return 0


if __name__ == "__main__":
    sys.exit(main())
