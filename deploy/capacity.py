#!/usr/bin/env python3
"""The capacity of one `isocast serve` node, for sizing a cluster
(docs/SCALING.md): memory per loaded volume, the shell and the frame one
view keeps, uncached renders/s and composites/s with 1 render thread and
with every core, over loopback.

  deploy/capacity.py ISOCAST_EXE [--volume head | --data DIR --path REL]
                     [--size 512] [--views 8]

Starts its own node on a free port (nothing written to DIR), prints one
JSON object. Not a test and not run by CI: figures depend on the machine
and its load (the load average is printed with them).
"""
import argparse
import http.client
import json
import math
import os
import subprocess
import sys
import tempfile
import time


def rss_mb(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


class Node:
    def __init__(self, exe, threads, data):
        self.tmp = tempfile.mkdtemp(prefix="isocast-capacity-")
        cfg = os.path.join(self.tmp, "serve.json")
        with open(cfg, "w") as f:
            json.dump({"port": 0, "render_threads": threads, "render_workers": 1,
                       "render_cache_mb": 2048, "shell_cache_mb": 2048, "max_body_bytes": 1 << 20}, f)
        args = [exe, "serve", "--config", cfg] + (["--data", data] if data else [])
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        line = self.proc.stdout.readline()
        self.port = int(line.strip().rstrip("/").rsplit(":", 1)[1])

    def call(self, method, path, body=None):
        c = http.client.HTTPConnection("127.0.0.1", self.port, timeout=600)
        c.request(method, path, body=None if body is None else json.dumps(body),
                  headers={"Content-Type": "application/json"} if body is not None else {})
        r = c.getresponse()
        data = r.read()
        headers = {k.lower(): v for k, v in r.getheaders()}
        c.close()
        return r.status, headers, data

    def json(self, method, path, body=None):
        st, _, data = self.call(method, path, body)
        if st >= 300:
            raise RuntimeError(f"{method} {path}: {st} {data[:200]!r}")
        return json.loads(data)

    def stop(self):
        self.proc.terminate()
        self.proc.wait(30)


def rotated(camera, degrees):
    """The camera turned about the vertical (z, LPS superior) axis through look_at."""
    p, c = camera["position"], camera["look_at"]
    a = math.radians(degrees)
    dx, dy = p[0] - c[0], p[1] - c[1]
    out = dict(camera)
    out["position"] = [c[0] + dx * math.cos(a) - dy * math.sin(a), c[1] + dx * math.sin(a) + dy * math.cos(a), p[2]]
    return out


def measure(exe, args, threads):
    node = Node(exe, threads, args.data)
    try:
        base = rss_mb(node.proc.pid)
        if args.path:
            vid = node.json("POST", "/v1/volumes", {"path": args.path})["id"]
        else:
            vid = args.volume
        t0 = time.monotonic()
        while True:
            info = node.json("GET", f"/v1/volumes/{vid}")
            if info["status"] not in ("loading", "unloaded"):
                break
            time.sleep(0.05)
        load_s = time.monotonic() - t0
        if info["status"] != "ready":
            raise RuntimeError(f"{vid}: {info}")
        loaded = rss_mb(node.proc.pid)
        scene = {"width": args.size, "height": args.size, "layers": 2, "quality": "still"}
        st, h, _ = node.call("POST", f"/v1/volumes/{vid}/renders", scene)
        first = node.json("GET", f"/v1/volumes/{vid}/renders/{h['x-render-id']}")
        m0 = node.json("GET", "/v1/metrics")
        times = []
        for k in range(1, args.views + 1):
            body = dict(scene, camera=rotated(first["scene"]["camera"], 360.0 * k / (args.views + 1)))
            t = time.monotonic()
            st, h, _ = node.call("POST", f"/v1/volumes/{vid}/renders", body)
            times.append(time.monotonic() - t)
            if st != 200 or h.get("x-cache") != "miss":
                raise RuntimeError(f"render {k}: {st} {h.get('x-cache')}")
        rid = h["x-render-id"]
        ctimes = []
        for k in range(args.views):
            t = time.monotonic()
            st, _, _ = node.call("POST", f"/v1/volumes/{vid}/renders/{rid}/composite",
                                 {"tissues": [{"color": [k / args.views, 0.5, 0.5]}]})
            ctimes.append(time.monotonic() - t)
        m1 = node.json("GET", "/v1/metrics")
        frames = m1["render_cache"]["entries"]
        return {
            "render_threads": threads or os.cpu_count(),
            "volume": vid, "dims": info["dims"], "sample_type": info["sample_type"],
            "load_s": round(load_s, 2),
            "rss_mb": {"idle": round(base, 1), "volume_loaded": round(loaded, 1),
                       "after_renders": round(rss_mb(node.proc.pid), 1)},
            "volume_mb": round(loaded - base, 1),
            "shell_mb": round(m0["shell_cache"]["bytes"] / 2**20, 2),
            "shells_built_for_views": m1["shells_built_total"] - m0["shells_built_total"],
            "frame_mb_per_view": round(m1["render_cache"]["bytes"] / max(frames, 1) / 2**20, 2),
            "render_ms_p50": round(1000 * sorted(times)[len(times) // 2], 1),
            "renders_per_s": round(len(times) / sum(times), 2),
            "composite_ms_p50": round(1000 * sorted(ctimes)[len(ctimes) // 2], 1),
            "composites_per_s": round(len(ctimes) / sum(ctimes), 2),
        }
    finally:
        node.stop()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("exe")
    ap.add_argument("--volume", default="head")
    ap.add_argument("--data")
    ap.add_argument("--path")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--views", type=int, default=8)
    args = ap.parse_args()
    if bool(args.data) != bool(args.path):
        ap.error("--data and --path go together")
    out = {"load_average": os.getloadavg()[0], "cores": os.cpu_count(), "size": args.size, "views": args.views,
           "runs": [measure(args.exe, args, 1), measure(args.exe, args, 0)]}
    r1, rn = out["runs"]
    out["all_cores_over_one"] = round(rn["renders_per_s"] / r1["renders_per_s"], 2)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    sys.exit(main())
