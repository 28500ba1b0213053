#!/usr/bin/env bash
# Checks the locking annotations (ABSL_GUARDED_BY, ABSL_EXCLUSIVE_LOCKS_REQUIRED,
# ...) with clang's -Wthread-safety, as leveldb does: the build is GCC's, which
# ignores them, so every .cc that takes a lock (or includes a header that
# declares guarded members) is compiled once more with clang, syntax only,
# from build/compile_commands.json (deploy/build.sh writes it). Fails on any
# thread-safety warning, naming the file and line.
#   deploy/check-thread-safety.sh
set -euo pipefail
cd "$(dirname "$0")/.."
if ! command -v clang++ >/dev/null; then
  echo "thread-safety: clang++ is not installed (deploy/install-deps.sh installs clang)" >&2
  exit 1
fi
if [ ! -f build/compile_commands.json ]; then
  echo "thread-safety: build/compile_commands.json is missing: run deploy/build.sh first" >&2
  exit 1
fi
/usr/bin/python3 - "$(nproc)" <<'PY'
import concurrent.futures, json, os, re, shlex, subprocess, sys
jobs = int(sys.argv[1])
root = os.getcwd()
entries = json.load(open("build/compile_commands.json"))
marks = re.compile(r"ABSL_(GUARDED_BY|EXCLUSIVE_LOCKS_REQUIRED|LOCKS_EXCLUDED|SHARED_LOCKS_REQUIRED)|absl::Mutex")
# Headers that declare guarded members: a .cc including one is checked too.
headers = set()
for d in ("server", "client", "engine", "benchmarks"):
    for dirpath, _, files in os.walk(d):
        for f in files:
            p = os.path.join(dirpath, f)
            if f.endswith(".h") and marks.search(open(p, errors="replace").read()):
                headers.add(p)
def wanted(path):
    rel = os.path.relpath(path, root)
    if rel.startswith(("build", "tests/fuzz")) or not rel.endswith(".cc"):
        return False
    text = open(path, errors="replace").read()
    return bool(marks.search(text)) or any(f'#include "{h}"' in text for h in headers)
def command(e):
    args = e["arguments"] if "arguments" in e else shlex.split(e["command"])
    out, skip = ["clang++"], False
    for a in args[1:]:
        if skip:
            skip = False
            continue
        if a in ("-o", "-MF", "-MT", "-MQ"):
            skip = True
            continue
        if a in ("-c", "-MD", "-MMD") or a.startswith("-W"):
            continue
        out.append(a)
    return out + ["-fsyntax-only", "-Wthread-safety", "-Werror=thread-safety",
                  "-Wno-unknown-warning-option"]
todo = [e for e in entries if wanted(e["file"])]
def run(e):
    r = subprocess.run(command(e), cwd=e["directory"], capture_output=True, text=True)
    return e["file"], r.returncode, r.stderr
bad = 0
with concurrent.futures.ThreadPoolExecutor(jobs) as ex:
    for f, rc, err in ex.map(run, todo):
        if rc != 0:
            bad += 1
            print(f"thread-safety: {os.path.relpath(f, root)}:\n{err}", file=sys.stderr)
if bad:
    print(f"thread-safety: {bad} of {len(todo)} files fail clang -Wthread-safety", file=sys.stderr)
    sys.exit(1)
print(f"thread-safety: {len(todo)} files pass clang -Wthread-safety")
PY
