"""Checks that a rendered scenecast Deployment's shutdown and resource settings fit together.

The kubelet sends SIGTERM after the preStop sleep and SIGKILL at terminationGracePeriodSeconds;
the server drains for up to SCENECAST_GRACE_MS, and a request in flight ends within
SCENECAST_DEADLINE_MS. So deadline <= grace and preStop + grace < termination grace period.
Workers come from the CPU limit, and requests equal limits (docs/deploy.md).
"""
import sys

import yaml


def main(path):
    docs = [d for d in yaml.safe_load_all(open(path)) if d]
    (dep,) = [d for d in docs if d["kind"] == "Deployment"]
    pod = dep["spec"]["template"]["spec"]
    (c,) = [c for c in pod["containers"] if c["name"] == "scenecast"]
    env = {e["name"]: e for e in c.get("env", [])}
    deadline = int(env["SCENECAST_DEADLINE_MS"]["value"]) / 1000
    grace = int(env["SCENECAST_GRACE_MS"]["value"]) / 1000
    pre_stop = c["lifecycle"]["preStop"]["sleep"]["seconds"]
    termination = pod["terminationGracePeriodSeconds"]
    errors = []
    if deadline > grace:
        errors.append(f"deadline {deadline} s is longer than the drain grace {grace} s")
    if pre_stop + grace >= termination:
        errors.append(
            f"preStop {pre_stop} s + grace {grace} s >= terminationGracePeriodSeconds {termination}"
        )
    workers = env["SCENECAST_WORKERS"]["valueFrom"]["resourceFieldRef"]
    if workers["resource"] != "limits.cpu":
        errors.append("SCENECAST_WORKERS must follow limits.cpu")
    res = c["resources"]
    if res["requests"] != res["limits"]:
        errors.append(f"requests {res['requests']} differ from limits {res['limits']}")
    probes = {p: c[p]["httpGet"]["path"] for p in ("startupProbe", "readinessProbe", "livenessProbe")}
    if probes != {"startupProbe": "/readyz", "readinessProbe": "/readyz", "livenessProbe": "/healthz"}:
        errors.append(f"probes {probes}")
    if errors:
        sys.exit(f"{path}: " + "; ".join(errors))


if __name__ == "__main__":
    main(sys.argv[1])
