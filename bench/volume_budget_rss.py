#!/usr/bin/env python3
"""The service's memory under a loop that loads more volumes than fit its
budget (issue 14: "the service's RSS stays within its volume budget plus
render caches"). Not run by CI.

Writes a ~136 MB int16 NIfTI phantom (sphere, 512x512x260) into a scratch
folder (default: a new temporary folder, removed afterwards), links it under
several names (each its own volume), then for each isocast binary given:
starts `isocast serve --data DIR --config CFG` (volume_cache_mb, and small
render and shell caches), loads the volumes one after another through
POST /v1/volumes (each reloaded on its next turn after it was unloaded),
renders each, and samples VmRSS and VmHWM (/proc/PID/status) after every
load and render. Prints one row per step and a summary per binary: peak
RSS against the volume budget plus the render-cache budgets.

    python3 bench/volume_budget_rss.py --isocast build/cli/isocast [--isocast OTHER ...]
        [--budget-mb 300] [--cache-mb 32] [--volumes 5] [--rounds 2] [--slices 260]
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request


def status_kb(pid, key):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0


def request(port, method, path, body=None, timeout=120):
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(f"http://127.0.0.1:{port}{path}", data=data, method=method,
                                 headers={"Content-Type": "application/json"} if data else {})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def wait_up(port, proc, seconds=30):
    end = time.time() + seconds
    while time.time() < end:
        if proc.poll() is not None:
            raise SystemExit(f"isocast serve exited with {proc.returncode}")
        try:
            if request(port, "GET", "/v1/health", timeout=2)[0] == 200:
                return
        except OSError:
            pass
        time.sleep(0.1)
    raise SystemExit("isocast serve did not come up")


def load(port, name, seconds=300):
    status, body = request(port, "POST", "/v1/volumes", {"path": name})
    if status not in (200, 202):
        raise SystemExit(f"POST /v1/volumes {name}: {status} {body[:200]!r}")
    vid = json.loads(body)["id"]
    end = time.time() + seconds
    while time.time() < end:
        status, body = request(port, "GET", f"/v1/volumes/{vid}")
        state = json.loads(body).get("status")
        if state == "ready":
            return vid
        if state in ("failed", "gone"):
            raise SystemExit(f"{name}: {state}: {body[:300]!r}")
        time.sleep(0.02)
    raise SystemExit(f"{name}: not ready within {seconds} s")


def run(binary, data, names, args, port):
    cfg = os.path.join(data, "..", f"config-{port}.json")
    with open(cfg, "w") as f:
        json.dump({"volume_cache_mb": args.budget_mb, "render_cache_mb": args.cache_mb,
                   "shell_cache_mb": args.cache_mb}, f)
    proc = subprocess.Popen([binary, "serve", "--data", data, "--port", str(port), "--config", cfg],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rows = []
    try:
        wait_up(port, proc)
        idle = status_kb(proc.pid, "VmRSS")
        step = 0
        for r in range(args.rounds):
            for name in names:
                vid = load(port, name)
                after_load = (status_kb(proc.pid, "VmRSS"), status_kb(proc.pid, "VmHWM"))
                status, _ = request(port, "POST", "/v1/renders",
                                    {"volume": vid, "width": 256, "height": 256})
                if status != 200:
                    raise SystemExit(f"render of {name}: {status}")
                _, m = request(port, "GET", "/v1/metrics")
                vols = json.loads(m)["volumes"]
                after_render = (status_kb(proc.pid, "VmRSS"), status_kb(proc.pid, "VmHWM"))
                rows.append((step, name, after_load, after_render, vols["ready"], vols["bytes"],
                             vols.get("reserved_bytes")))
                step += 1
    finally:
        proc.terminate()
        proc.wait(30)
    return idle, rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--isocast", action="append", required=True, help="an isocast binary (repeat to compare)")
    ap.add_argument("--budget-mb", type=int, default=300)
    ap.add_argument("--cache-mb", type=int, default=32, help="render_cache_mb and shell_cache_mb")
    ap.add_argument("--volumes", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--slices", type=int, default=260)
    ap.add_argument("--scratch", help="folder for the phantom (default: a new temporary folder)")
    ap.add_argument("--port", type=int, default=18790)
    args = ap.parse_args()
    scratch = args.scratch or tempfile.mkdtemp(prefix="isocast-budget-")
    data = os.path.join(scratch, "data")
    try:
        os.makedirs(data, exist_ok=True)
        first = os.path.join(data, "v0.nii")
        if not os.path.exists(first):
            gz = os.path.join(scratch, "gz")
            subprocess.run([args.isocast[0], "phantom", "sphere", "--slices", str(args.slices), "--out", gz,
                            "--format", "nifti", "--force"], check=True, stdout=subprocess.DEVNULL)
            subprocess.run([args.isocast[0], "convert", os.path.join(gz, "sphere.nii.gz"), "--out", first],
                           check=True, stdout=subprocess.DEVNULL)
        names = [f"v{n}.nii" for n in range(args.volumes)]
        for name in names[1:]:
            path = os.path.join(data, name)
            if not os.path.exists(path):
                shutil.copyfile(first, path)
        one_mb = os.path.getsize(first) / 2**20
        limit_mb = args.budget_mb + 2 * args.cache_mb
        print(f"volumes: {args.volumes} x {one_mb:.0f} MB NIfTI, {args.rounds} rounds; budget "
              f"{args.budget_mb} MB, render + shell caches {2 * args.cache_mb} MB")
        for n, binary in enumerate(args.isocast):
            idle, rows = run(binary, data, names, args, args.port + n)
            print(f"\n{binary}: idle RSS {idle / 1024:.0f} MB")
            print("step volume  RSS@load HWM@load  RSS@render HWM@render  ready  volumes.bytes  reserved")
            for step, name, (rl, hl), (rr, hr), ready, vb, res in rows:
                print(f"{step:4d} {name:7s} {rl / 1024:8.0f} {hl / 1024:8.0f} {rr / 1024:11.0f} {hr / 1024:10.0f}"
                      f"  {ready:5d}  {vb / 2**20:10.1f} MB  {res}")
            peak = max(max(hl, hr) for _, _, (_, hl), (_, hr), _, _, _ in rows) / 1024
            print(f"peak VmHWM {peak:.0f} MB; budget + caches {limit_mb} MB; + idle RSS "
                  f"{limit_mb + idle / 1024:.0f} MB; peak - idle - budget - caches = "
                  f"{peak - idle / 1024 - limit_mb:+.0f} MB")
    finally:
        if not args.scratch:
            shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
