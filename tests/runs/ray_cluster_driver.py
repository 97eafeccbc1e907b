"""Runs a sweep on a real multi-node Ray cluster on this machine and kills a node mid-run.

Used by tests/runs/test_ray_cluster.py; it must run inside a private network namespace that holds
only loopback (``unshare -n python tests/runs/ray_cluster_driver.py SPEC OUT``), so that every
Ray server listens on, and every Ray packet goes to, 127.0.0.1 only.

SPEC (json): {"sweep_args": [...], "root": ..., "hidden": ..., "temp_dir": ...}. The script
1. brings up loopback and starts three Ray nodes with ``ray start`` (each in its own session,
   so that it can be killed by its process ids): the head, a worker, and an "island" worker in
   a private mount namespace where the folder ``hidden`` is an empty tmpfs;
2. runs ``focus-drake sweep --executor ray`` with its root under ``hidden``: the storage check
   must refuse it (the island node cannot see the root);
3. runs the sweep on ``root`` (every node sees it) and, as soon as a run on a worker node has
   finished an episode but not its last fine-tuning, SIGKILLs every process of that node
   (raylet, agents, the task's worker);
4. waits for the sweep, tears the cluster down (always), and writes OUT (json).
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

HEAD_PORT = 6390
NODE_PORTS = {"head": 7101, "worker": 7102, "island": 7103}


def session_pids(sid: int) -> list[int]:
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[3]) == sid:
            pids.append(int(entry))
    return pids


def kill_session(proc: subprocess.Popen) -> list[int]:
    """SIGKILL every process of the node started as ``proc`` (its own session), by pid."""
    pids = session_pids(proc.pid)
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        pass
    return pids


def main(spec_path: str, out_path: str) -> int:
    spec = json.loads(Path(spec_path).read_text())
    # /proc/self/net is this process's network namespace (/sys/class/net is the mount's).
    interfaces = sorted(line.split(":")[0].strip() for line in Path("/proc/self/net/dev").read_text().splitlines()[2:])
    if interfaces != ["lo"]:
        print(f"refusing to start Ray: not in a private network namespace (interfaces {interfaces}); "
              "run under `unshare -n`", file=sys.stderr)
        return 3
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    bindir = Path(sys.executable).parent
    ray_cli, fd_cli = str(bindir / "ray"), str(bindir / "focus-drake")
    # Token authentication with this test's own token (never ~/.ray/auth_token): every node and
    # every driver below get it through the environment.
    token = Path(spec["temp_dir"]) / "auth_token"
    token.write_text(secrets.token_hex(32))
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "OMP_NUM_THREADS": "1", "RAY_AUTH_MODE": "token",
           "RAY_AUTH_TOKEN_PATH": str(token)}
    os.environ.update({k: env[k] for k in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN_PATH")})
    logs = Path(spec["temp_dir"]) / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    common = ["--block", "--node-ip-address=127.0.0.1", "--num-cpus=1", "--disable-usage-stats"]
    nodes: dict[str, subprocess.Popen] = {}
    result: dict = {"events": []}
    t0 = time.time()

    def event(text):
        result["events"].append(f"{time.time() - t0:7.1f} s  {text}")

    def start(name, argv):
        with open(logs / f"{name}.log", "wb") as log:
            nodes[name] = subprocess.Popen(argv, start_new_session=True, stdout=log, stderr=subprocess.STDOUT,
                                           env=env, stdin=subprocess.DEVNULL)

    try:
        start("head", [ray_cli, "start", "--head", f"--port={HEAD_PORT}", "--include-dashboard=false",
                       f"--temp-dir={spec['temp_dir']}", f"--node-manager-port={NODE_PORTS['head']}", *common])
        addr = f"127.0.0.1:{HEAD_PORT}"
        join = [ray_cli, "start", f"--address={addr}", *common]
        import ray

        deadline = time.time() + 180
        while True:
            try:
                ray.init(address=addr, log_to_driver=False, logging_level="warning")
                break
            except Exception:  # noqa: BLE001 - the head is still starting
                if time.time() > deadline:
                    raise
                time.sleep(0.5)

        def wait_nodes(count):
            while sum(n["Alive"] for n in ray.nodes()) < count:
                if time.time() > deadline:
                    raise RuntimeError(f"cluster did not come up: {len(ray.nodes())} nodes of {count}")
                time.sleep(0.2)

        # One node at a time: nodes joining at once on one machine can race for the same ports.
        start("worker", [*join, f"--node-manager-port={NODE_PORTS['worker']}"])
        wait_nodes(2)
        hidden = spec["hidden"]
        island = ("mount -t tmpfs none \"$0\" && exec \"$@\"")
        start("island", ["unshare", "-m", "sh", "-c", island, hidden, *join,
                         f"--node-manager-port={NODE_PORTS['island']}"])
        wait_nodes(3)
        node_of_port = {n["NodeManagerPort"]: n["NodeID"] for n in ray.nodes() if n["Alive"]}
        result["node_ids"] = {name: node_of_port[port] for name, port in NODE_PORTS.items()}
        result["node_addresses"] = sorted({n["NodeManagerAddress"] for n in ray.nodes()})
        ray.shutdown()
        event("cluster up: " + ", ".join(f"{k} {v[:8]}" for k, v in result["node_ids"].items()))

        # 2. a root that one node cannot see is refused before anything runs
        refused = subprocess.run([fd_cli, "sweep", "--executor", "ray", "--address", addr,
                                  "--root", str(Path(hidden) / "sweep"), "--no-progress", *spec["sweep_args"]],
                                 capture_output=True, text=True, env=env, timeout=300)
        result["refused"] = {"returncode": refused.returncode, "stderr": refused.stderr,
                             "stdout": refused.stdout}
        event(f"hidden-root sweep exited {refused.returncode}")

        # 3. the sweep; kill the worker node running a run mid-way
        root = Path(spec["root"])
        sweep = subprocess.Popen([fd_cli, "sweep", "--executor", "ray", "--address", addr, "--root", str(root),
                                  "--no-progress", *spec["sweep_args"]],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        event("sweep started")
        from focus_drake.runs.online.run_folder import (
            completed_episodes,
            iteration_done,
            read_config,
        )
        from focus_drake.runs.sweep import attempts

        by_id = {v: k for k, v in result["node_ids"].items()}
        killed = None
        deadline = time.time() + 900
        while sweep.poll() is None and killed is None and time.time() < deadline:
            for run, recs in attempts(root).items():
                node = by_id.get(recs[-1]["node"])
                run_dir = root / run
                if node in (None, "head") or len(recs) > 1 or not (run_dir / "config.json").exists():
                    continue
                last = read_config(run_dir).iterations - 1
                done = completed_episodes(run_dir)
                if done >= 1 and not iteration_done(run_dir, last):
                    pids = kill_session(nodes.pop(node))
                    killed = {"node": node, "node_id": result["node_ids"][node], "run": run,
                              "episodes_done": done, "pids": len(pids)}
                    event(f"killed node {node} ({len(pids)} processes) while it ran {run} "
                          f"({done} episodes done)")
                    break
            time.sleep(0.05)
        result["killed"] = killed
        try:
            out, err = sweep.communicate(timeout=max(1.0, deadline - time.time()))
        except subprocess.TimeoutExpired:
            sweep.kill()
            out, err = sweep.communicate()
        result["sweep"] = {"returncode": sweep.returncode, "stdout": out, "stderr": err}
        event(f"sweep exited {sweep.returncode}")
    except Exception as exc:  # noqa: BLE001 - reported to the test, which fails on it
        result["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        for name in list(nodes):
            kill_session(nodes.pop(name))
        event("cluster torn down")
        Path(out_path).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
