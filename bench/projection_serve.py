#!/usr/bin/env python3
"""MIP requests through the service, as the viewer sends them (issue 13:
the projections walk the volume's range tree). Not run by CI.

For each isocast binary, in turn and for --rounds rounds (base, new, base,
new, so load on the machine hits both alike): starts `isocast serve --data
ROOT` on a free port, loads one volume (a file or DICOM folder under ROOT,
read only), then sends --views MIP requests of 512x512 (still quality), each
from another oblique direction around the volume's centre (each a render
cache miss), and prints the server's X-Projection-Ms per request. The first
request of a volume also prepares what the projection needs; the later
ones show the per-request cost.

    python3 bench/projection_serve.py BASE_ISOCAST NEW_ISOCAST
        [--root ../shared/data/real] [--volume dcm_qa_ct/In/Philips/S21610/S2010]
        [--views 6] [--rounds 2] [--mode mip] [--size 512]
"""
import argparse
import json
import math
import os
import socket
import subprocess
import time
import urllib.request


def request(base, path, body=None):
    data = json.dumps(body).encode() if body is not None else None
    headers = {"Content-Type": "application/json"} if data else {}
    with urllib.request.urlopen(urllib.request.Request(base + path, data=data, headers=headers), timeout=600) as r:
        return dict(r.headers), r.read()


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(binary, args):
    port = free_port()
    server = subprocess.Popen([binary, "serve", "--data", args.root, "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(200):
            try:
                request(base, "/v1/health")
                break
            except OSError:
                time.sleep(0.05)
        vid = json.loads(request(base, "/v1/volumes", {"path": args.volume})[1])["id"]
        while True:
            v = json.loads(request(base, "/v1/volumes/" + vid)[1])
            if v["status"] == "ready":
                break
            if v["status"] == "failed":
                raise SystemExit(f"{binary}: {v.get('error')}")
            time.sleep(0.1)
        a, d = v["affine"], v["dims"]
        centre = [sum(a[r][k] * (d[k] - 1) / 2 for k in range(3)) + a[r][3] for r in range(3)]
        ms = []
        for i in range(args.views):
            angle = 0.3 + 0.37 * i
            position = [centre[0] + 400 * math.sin(angle), centre[1] - 400 * math.cos(angle), centre[2] + 100]
            body = {"volume": vid, "mode": args.mode, "width": args.size, "height": args.size,
                    "camera": {"projection": "orthographic", "look_at": centre, "position": position,
                               "up": [0, 0, 1], "height_mm": 300}}
            if args.mode == "cvp":
                body["threshold"] = 300
            ms.append(float(request(base, "/v1/projections", body)[0]["X-Projection-Ms"]))
        return ms
    finally:
        server.terminate()
        server.wait()


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("base")
    p.add_argument("new")
    p.add_argument("--root", default=os.environ.get("ISOCAST_REAL_DATA", "../shared/data/real"))
    p.add_argument("--volume", default="dcm_qa_ct/In/Philips/S21610/S2010")
    p.add_argument("--views", type=int, default=6)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--mode", default="mip", choices=["mip", "minip", "cvp"])
    p.add_argument("--size", type=int, default=512)
    args = p.parse_args()
    best = {}
    for _ in range(args.rounds):
        for name, binary in (("base", args.base), ("new", args.new)):
            ms = run(binary, args)
            print(f"{name:4} first {ms[0]:7.1f} ms, then " + " ".join(f"{m:6.1f}" for m in ms[1:]))
            later = best.setdefault(name, [])
            later.extend(ms[1:])
    b, n = sorted(best["base"]), sorted(best["new"])
    print(f"median of the later requests: base {b[len(b) // 2]:.1f} ms, new {n[len(n) // 2]:.1f} ms, "
          f"new/base {n[len(n) // 2] / b[len(b) // 2]:.2f}")


if __name__ == "__main__":
    main()
