#!/usr/bin/env python3
"""Consistent hashing on /v1/volumes/{vid} against round-robin (issue 17):
the same request mix through HAProxy in front of 3 nodes, once per
balance, reporting the shell-cache hit rate (summed over the nodes),
volume loads, render_unknown answers (a re-composite reaching a node that
does not hold the render; the client renders again) and p50/p99 latency.

  bench/cluster_balance.py ISOCAST_EXE [--clients 6] [--gestures 6] [--size 128]

Each client is a viewer on one volume: per gesture one uncached still
render at a new camera angle, then two colour re-composites of it (a
render_unknown is followed by the render again and counted). Not run by
CI; figures depend on the machine's load (printed with them).
"""
import argparse
import http.client
import json
import os
import subprocess
import tempfile
import sys
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "deploy"))
sys.path.insert(0, os.path.join(HERE, "..", "tests", "cluster"))
from capacity import rotated  # noqa: E402  (the camera turned about the vertical)
from cluster_test import free_base_port  # noqa: E402
CLUSTER = os.path.join(HERE, "..", "scripts", "cluster.sh")
VOLUMES = ["head", "head-tilted", "colon"]


def call(port, method, path, body=None):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=120)
    t = time.monotonic()
    c.request(method, path, body=None if body is None else json.dumps(body),
              headers={"Content-Type": "application/json"} if body is not None else {})
    r = c.getresponse()
    data = r.read()
    ms = 1000 * (time.monotonic() - t)
    h = {k.lower(): v for k, v in r.getheaders()}
    c.close()
    return r.status, h, data, ms


def percentile(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def run(exe, balance, args):
    tmp = tempfile.mkdtemp(prefix="cluster-bench-")
    env = dict(os.environ, ISOCAST=exe, TMPDIR=tmp)
    env.pop("XDG_RUNTIME_DIR", None)
    P = free_base_port()
    r = subprocess.run(["bash", CLUSTER, "start", "--nodes", "3", "--port", str(P), "--balance", balance],
                       capture_output=True, text=True, env=env, timeout=120)
    if r.returncode != 0:
        raise RuntimeError(r.stderr)
    ports = [n["port"] for n in json.loads(r.stdout)["nodes"]]
    try:
        # Every volume ready through the balancer first (with round-robin
        # that loads it on whichever node answers; later requests load it
        # on the others).
        cameras = {}
        for v in VOLUMES:
            while True:
                info = json.loads(call(P, "GET", f"/v1/volumes/{v}")[2])
                if info["status"] == "ready":
                    break
                time.sleep(0.05)
            # An anterior orthographic view of the box's centre (LPS: -y).
            a, n = info["affine"], [d - 1 for d in info["dims"]]
            centre = [a[r][3] + sum(a[r][c] * n[c] / 2 for c in range(3)) for r in range(3)]
            extent = max(abs(a[r][c]) * n[c] for r in range(3) for c in range(3))
            cameras[v] = {"projection": "orthographic", "look_at": centre, "up": [0, 0, 1],
                          "position": [centre[0], centre[1] - 2 * extent, centre[2]], "height_mm": 1.2 * extent}
        base = [json.loads(call(p, "GET", "/v1/metrics")[2])["shell_cache"] for p in ports]
        lat, counts, lock = [], {"render_unknown": 0, "loading": 0, "errors": 0, "requests": 0}, threading.Lock()

        def request(method, path, body=None):
            while True:
                st, h, data, ms = call(P, method, path, body)
                with lock:
                    lat.append(ms)
                    counts["requests"] += 1
                    if st == 409:
                        counts["loading"] += 1
                if st != 409:
                    return st, h, data
                time.sleep(0.05)

        def viewer(i):
            v = VOLUMES[i % len(VOLUMES)]
            for g in range(args.gestures):
                deg = 360.0 * (i * args.gestures + g + 1) / (args.clients * args.gestures + 1)
                scene = {"width": args.size, "height": args.size, "layers": 2, "camera": rotated(cameras[v], deg)}
                st, h, _ = request("POST", f"/v1/volumes/{v}/renders", scene)
                rid = h.get("x-render-id")
                for k in range(2):
                    st, _, data = request("POST", f"/v1/volumes/{v}/renders/{rid}/composite",
                                          {"tissues": [{"color": [0.3 + 0.3 * k, 0.5, 0.5]}]})
                    if st == 404 and json.loads(data).get("code") == "render_unknown":
                        with lock:
                            counts["render_unknown"] += 1
                        st, h, _ = request("POST", f"/v1/volumes/{v}/renders", scene)  # the viewer's path
                        rid = h.get("x-render-id")
                    elif st != 200:
                        with lock:
                            counts["errors"] += 1

        t0 = time.monotonic()
        threads = [threading.Thread(target=viewer, args=(i,)) for i in range(args.clients)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        wall = time.monotonic() - t0
        hits = misses = loaded = 0
        for p, b in zip(ports, base):
            m = json.loads(call(p, "GET", "/v1/metrics")[2])
            hits += m["shell_cache"]["hits"] - b["hits"]
            misses += m["shell_cache"]["misses"] - b["misses"]
            loaded += m["volumes"]["ready"]
        return {"balance": balance, "requests": counts["requests"], "wall_s": round(wall, 1),
                "shell_hit_rate": round(hits / max(hits + misses, 1), 3), "shell_misses": misses,
                "volumes_loaded_over_nodes": loaded, "render_unknown": counts["render_unknown"],
                "answered_409_loading": counts["loading"], "errors": counts["errors"],
                "p50_ms": round(percentile(lat, 0.5), 1), "p99_ms": round(percentile(lat, 0.99), 1)}
    finally:
        subprocess.run(["bash", CLUSTER, "stop", "--port", str(P)], env=env, timeout=120)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("exe")
    ap.add_argument("--clients", type=int, default=6)
    ap.add_argument("--gestures", type=int, default=6)
    ap.add_argument("--size", type=int, default=128)
    args = ap.parse_args()
    exe = os.path.abspath(args.exe)
    out = {"load_average": os.getloadavg()[0], "clients": args.clients, "gestures": args.gestures, "size": args.size,
           "runs": [run(exe, "uri", args), run(exe, "roundrobin", args)]}
    h, rr = out["runs"]
    out["p50_roundrobin_over_hash"] = round(rr["p50_ms"] / h["p50_ms"], 2)
    out["p99_roundrobin_over_hash"] = round(rr["p99_ms"] / h["p99_ms"], 2)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
