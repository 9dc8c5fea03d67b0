#!/usr/bin/env python3
"""Three `isocast serve` nodes behind HAProxy on loopback (issue 17):
scripts/cluster.sh start, affinity and spread by URL, a node killed
(failover and render_unknown), a rolling restart under a request loop.
The nodes read one shared data folder and one Orthanc (Debian's, with its
DICOMweb plugin, started here on loopback as the Orthanc integration test
starts it): a series in Orthanc loads and renders on the node its id
hashes to, and again on another node after a failover.

  cluster_test.py ISOCAST_EXE

Exits 77 (skipped) when haproxy or curl is missing (scripts/setup.sh
installs both); without Orthanc the Orthanc checks fail. Every wait polls against a deadline; no sleep is an
assertion. Times are printed, never asserted.
"""
import hashlib
import http.client
import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
CLUSTER = os.path.join(HERE, "..", "..", "scripts", "cluster.sh")
VOLUMES = ["voxel", "cube", "cone"]  # small phantoms: every node has them
ORTHANC = "/usr/sbin/Orthanc"
DICOMWEB_PLUGIN = "/usr/share/orthanc/plugins/libOrthancDicomWeb.so"
SCENE = {"width": 24, "height": 24, "layers": 2}
T0 = time.monotonic()
failures = 0


def log(msg):
    print(f"[{time.monotonic() - T0:5.1f} s] {msg}", flush=True)


def check(ok, what):
    global failures
    log(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures += 1
    return ok


def free_base_port():
    """A port P with P .. P+3 free on loopback."""
    for _ in range(50):
        p = random.randrange(20000, 32000, 8)  # below the ephemeral range
        try:
            for q in range(p, p + 4):
                with socket.socket() as s:
                    s.bind(("127.0.0.1", q))
            return p
        except OSError:
            continue
    raise RuntimeError("no 4 free ports")


def request(port, method, path, body=None, timeout=30, headers=None):
    """(status, headers as a dict of lower-case names, body bytes)."""
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=timeout)
    try:
        headers = dict(headers or {})
        data = None
        if body is not None:
            data = json.dumps(body).encode()
            headers["Content-Type"] = "application/json"
        c.request(method, path, body=data, headers=headers)
        r = c.getresponse()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
    finally:
        c.close()


class Orthanc:
    """Debian's Orthanc on a free loopback port, storage in a temporary
    folder of its own (it runs as nobody when started by root). Each attempt
    has a name of its own and counts as started only when /system answers
    with it; one whose port was taken meanwhile is tried on another."""

    def __init__(self):
        self.dir = tempfile.mkdtemp(prefix="isocast-cluster-orthanc-")
        os.chmod(self.dir, 0o777)
        self.proc, self.port, self.url = None, None, None
        for attempt in range(5):
            self.stop()
            with socket.socket() as s:
                s.bind(("127.0.0.1", 0))
                port = s.getsockname()[1]
            name = f"isocast-cluster-{os.getpid()}-{attempt}"
            run = os.path.join(self.dir, name)
            os.makedirs(run)
            os.chmod(run, 0o777)
            conf = os.path.join(run, "orthanc.json")
            with open(conf, "w") as f:
                json.dump({"Name": name, "StorageDirectory": os.path.join(run, "storage"),
                           "IndexDirectory": os.path.join(run, "index"), "HttpPort": port,
                           "DicomServerEnabled": False, "RemoteAccessAllowed": False,
                           "AuthenticationEnabled": False, "HttpServerEnabled": True,
                           "Plugins": [DICOMWEB_PLUGIN], "DicomWeb": {"Enable": True, "Root": "/dicom-web/"}}, f)
            cmd = [ORTHANC, conf]
            if os.geteuid() == 0:
                cmd = ["runuser", "-u", "nobody", "--"] + cmd
            with open(os.path.join(run, "orthanc.log"), "w") as out:
                self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
            end = time.monotonic() + 20
            while time.monotonic() < end and self.proc.poll() is None:
                try:
                    st, _, body = request(port, "GET", "/system", timeout=2)
                    if st == 200:
                        if json.loads(body).get("Name") == name:
                            self.port, self.url = port, f"http://127.0.0.1:{port}"
                            return
                        break  # another process's Orthanc on that port
                except OSError:
                    pass
                time.sleep(0.1)

    def upload(self, files):
        for f in files:
            with open(f, "rb") as fh:
                c = http.client.HTTPConnection("127.0.0.1", self.port, timeout=30)
                c.request("POST", "/instances", body=fh.read(), headers={"Content-Type": "application/dicom"})
                r = c.getresponse()
                r.read()
                c.close()
                if r.status != 200:
                    return False
        return True

    def series_uids(self):
        _, _, body = request(self.port, "GET", "/series")
        return [json.loads(request(self.port, "GET", f"/series/{s}")[2])["MainDicomTags"]["SeriesInstanceUID"]
                for s in json.loads(body)]

    def stop(self):
        if self.proc and self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self.proc = None

    def close(self):
        self.stop()
        shutil.rmtree(self.dir, ignore_errors=True)


def until(limit_s, what, fn):
    """fn() polled until truthy, at most limit_s seconds; its value or None."""
    end = time.monotonic() + limit_s
    while True:
        v = fn()
        if v:
            return v
        if time.monotonic() > end:
            check(False, f"{what} within {limit_s} s")
            return None
        time.sleep(0.05)


def cluster(*args, env=None):
    return subprocess.run(["bash", CLUSTER, *args], capture_output=True, text=True, env=env, timeout=120)


def node_states(env, P):
    """HAProxy's view of each node, from cluster.sh status."""
    r = cluster("status", "--port", str(P), env=env)
    return {n["name"]: n["state"] for n in json.loads(r.stdout)["nodes"]} if r.returncode == 0 else {}


def ready(port, vid):
    st, _, body = request(port, "GET", f"/v1/volumes/{vid}")
    return st == 200 and json.loads(body)["status"] == "ready"


def tree_digest(folder):
    h = hashlib.sha256()
    for root, dirs, files in sorted(os.walk(folder)):
        dirs.sort()
        for f in sorted(files):
            p = os.path.join(root, f)
            st = os.stat(p)
            h.update(f"{os.path.relpath(p, folder)} {st.st_size} {st.st_mtime_ns}\n".encode())
            with open(p, "rb") as fh:
                h.update(fh.read())
    return h.hexdigest()


def main():
    if len(sys.argv) != 2:
        print("usage: cluster_test.py ISOCAST_EXE", file=sys.stderr)
        return 2
    exe = os.path.abspath(sys.argv[1])
    for tool in ("haproxy", "curl"):
        if shutil.which(tool) is None:
            print(f"cluster test: {tool} not found (scripts/setup.sh installs it): skipped")
            return 77
    tmp = tempfile.mkdtemp(prefix="cluster-test-")
    env = dict(os.environ, ISOCAST=exe, TMPDIR=tmp)
    env.pop("XDG_RUNTIME_DIR", None)
    # A data folder the nodes may read: nothing may be written into it.
    data = os.path.join(tmp, "data")
    subprocess.run([exe, "phantom", "cone", "--out", data, "--format", "nifti"], check=True,
                   capture_output=True, timeout=60)
    before = tree_digest(data)
    # One Orthanc all nodes read, holding a DICOM phantom series.
    t_orthanc = time.monotonic()
    orthanc = Orthanc()
    series_uid = None
    if check(orthanc.url is not None, f"Orthanc started on loopback ({ORTHANC}, {DICOMWEB_PLUGIN})"):
        dicom = os.path.join(tmp, "dicom")
        subprocess.run([exe, "phantom", "cone", "--out", dicom, "--format", "dicom"], check=True,
                       capture_output=True, timeout=60)
        files = sorted(os.path.join(root, f) for root, _, fs in os.walk(dicom) for f in fs)
        uids = orthanc.series_uids() if orthanc.upload(files) else []
        if check(len(uids) == 1, f"{len(files)} instances uploaded to Orthanc: one series {uids} "
                                 f"({time.monotonic() - t_orthanc:.1f} s)"):
            series_uid = uids[0]
    P = free_base_port()
    args = ["start", "--nodes", "3", "--port", str(P), "--data", data]
    if orthanc.url:
        args += ["--orthanc", orthanc.url]
    r = cluster(*args, env=env)
    if not check(r.returncode == 0, f"cluster.sh start --nodes 3 --port {P}: {r.stderr.strip()}"):
        cluster("stop", "--port", str(P), env=env)
        orthanc.close()
        return 1
    run_dir = os.path.join(tmp, f"isocast-cluster-{os.getuid()}-{P}")
    try:
        status = json.loads(r.stdout)
        check(status["balancer"] == P and [n["name"] for n in status["nodes"]] == ["node1", "node2", "node3"]
              and [n["port"] for n in status["nodes"]] == [P + 1, P + 2, P + 3]
              and all(isinstance(n["pid"], int) and n["state"] == "UP" for n in status["nodes"]),
              f"status: {r.stdout.strip()}")
        ports = {n["name"]: n["port"] for n in status["nodes"]}
        pids = {n["name"]: n["pid"] for n in status["nodes"]}
        request_ids(P, run_dir)
        scenario(P, ports, pids, env, series_uid)
    finally:
        orthanc.close()
        r = cluster("stop", "--port", str(P), env=env)
        check(r.returncode == 0 and not os.path.exists(run_dir), "cluster.sh stop: run folder removed")
        st = cluster("status", "--port", str(P), env=env)
        check(st.returncode != 0, "status after stop: no cluster")
        check(tree_digest(data) == before, "the data folder is unchanged (names, sizes, mtimes, bytes)")
        shutil.rmtree(tmp, ignore_errors=True)
    log(f"{'FAILED' if failures else 'passed'}: {failures} failure(s)")
    return 1 if failures else 0


def orthanc_volume(P, series_uid, dead=None):
    """The Orthanc series through the balancer: its id from POST /v1/volumes,
    loaded under that id on the node it hashes to, rendered there. The
    node's name, or None."""
    src = {"orthanc": {"series": series_uid}}
    st, h, body = request(P, "POST", "/v1/volumes", src)
    vid = json.loads(body).get("id", "") if st in (200, 202) else ""
    st2, h2, body2 = request(P, "POST", f"/v1/volumes/{vid}", src)
    if not check(vid.startswith("o-") and st2 in (200, 202) and json.loads(body2).get("id") == vid,
                 f"Orthanc series: id {vid} ({st}), loaded by {h2.get('x-isocast-node')} ({st2})"):
        return None, vid
    until(30, f"{vid} ready through the balancer", lambda: ready(P, vid))
    st3, h3, _ = request(P, "POST", f"/v1/volumes/{vid}/renders", SCENE)
    node = h3.get("x-isocast-node")
    check(st3 == 200 and node == h2.get("x-isocast-node") and node not in (None, dead),
          f"{vid} rendered by the node that loaded it from Orthanc ({st3}, {node})")
    return node, vid


def request_ids(P, run_dir):
    """The balancer sets a UUID as X-Request-Id when the client sends none
    and passes a client's own on; the node answers it and logs it (its
    access log on stderr, in cluster.sh's node log)."""
    st, h, _ = request(P, "GET", "/v1/volumes")
    rid = h.get("x-request-id", "")
    check(st == 200 and len(rid) == 36 and rid.count("-") == 4
          and all(ch in "0123456789abcdef-" for ch in rid.lower()), f"X-Request-Id from the balancer: {rid}")
    st, h, _ = request(P, "GET", "/v1/volumes?PatientID=SECRET-1", headers={"X-Request-Id": "client-abc-1"})
    check(h.get("x-request-id") == "client-abc-1", f"a client's X-Request-Id passed on: {h.get('x-request-id')}")

    def logged():
        lines = []
        for name in ("node1", "node2", "node3"):
            with open(os.path.join(run_dir, f"{name}.log"), errors="replace") as f:
                lines += [(name, l) for l in f if "id=client-abc-1 " in l or f"id={rid} " in l]
        return lines if len(lines) == 2 else None
    lines = until(5, "both requests in the nodes' access logs", logged) or []
    check(len(lines) == 2 and all("path=/v1/volumes" in l and "SECRET" not in l for _, l in lines)
          and any("path=/v1/volumes?PatientID status=" in l for _, l in lines),
          f"access log lines: {[l.strip()[25:110] for _, l in lines]}")


def scenario(P, ports, pids, env, series_uid):
    # 1. Affinity: every request of one volume on one node; volumes spread.
    owner, rids = {}, {}
    for v in VOLUMES:
        until(20, f"{v} ready through the balancer", lambda: ready(P, v))
        answers = []
        st, h, _ = request(P, "POST", f"/v1/volumes/{v}/renders", SCENE)
        answers.append((st, h.get("x-isocast-node")))
        rid = h.get("x-render-id")
        rids[v] = rid
        for method, path, body in [
            ("GET", f"/v1/volumes/{v}", None),
            ("GET", f"/v1/volumes/{v}/renders/{rid}", None),
            ("GET", f"/v1/volumes/{v}/renders/{rid}/depth.exr", None),
            ("POST", f"/v1/volumes/{v}/renders/{rid}/composite", {"tissues": [{"opacity": 0.5}]}),
            ("POST", f"/v1/volumes/{v}/projections", {"mode": "mip", "width": 16, "height": 16}),
            ("POST", f"/v1/volumes/{v}/renders", dict(SCENE, width=20)),
        ]:
            st, h, _ = request(P, method, path, body)
            answers.append((st, h.get("x-isocast-node")))
        nodes = {n for _, n in answers}
        check(all(st == 200 for st, _ in answers) and len(nodes) == 1 and None not in nodes,
              f"{v}: 7 requests all 200 from one node {sorted(map(str, nodes))}")
        owner[v] = answers[0][1]
    check(len(set(owner.values())) >= 2, f"volumes spread over nodes: {owner}")
    # A file of the shared data folder: POST /v1/volumes answers its id (on
    # the node that hash picks), POST /v1/volumes/{vid} loads it on the
    # node that owns the id, where its renders go.
    st, h, body = request(P, "POST", "/v1/volumes", {"path": "cone.nii.gz"})
    vid = json.loads(body).get("id", "") if st in (200, 202) else ""
    st2, h2, body2 = request(P, "POST", f"/v1/volumes/{vid}", {"path": "cone.nii.gz"})
    check(vid.startswith("f-") and st2 in (200, 202) and json.loads(body2).get("id") == vid,
          f"file volume {vid}: id from {h.get('x-isocast-node')}, loaded by {h2.get('x-isocast-node')} ({st2})")
    until(20, f"{vid} ready through the balancer", lambda: ready(P, vid))
    st, h3, _ = request(P, "POST", f"/v1/volumes/{vid}/renders", SCENE)
    check(st == 200 and h3.get("x-isocast-node") == h2.get("x-isocast-node"),
          f"{vid} rendered by the node that loaded it ({st}, {h3.get('x-isocast-node')})")
    # Only the owner loaded its volume (each node's own list, asked directly).
    for v in VOLUMES:
        states = {}
        for name, port in ports.items():
            _, _, body = request(port, "GET", "/v1/volumes")
            states[name] = next(e["status"] for e in json.loads(body) if e["id"] == v)
        check(all((s == "ready") == (name == owner[v]) for name, s in states.items()),
              f"{v} loaded on {owner[v]} only: {states}")

    # The Orthanc series (the node that answered its id may have loaded it
    # too: POST /v1/volumes hashes by its own path); ready on its node,
    # asked directly.
    if series_uid:
        o_node, o_vid = orthanc_volume(P, series_uid)
        if o_node in ports:
            check(ready(ports[o_node], o_vid), f"{o_vid} ready on {o_node}, asked directly")

    # 2. Failover: the cone's node killed; HAProxy marks it down, the cone
    # hashes to another node, which loads it on first use; the old render
    # id is unknown there (404 render_unknown: the viewer renders again).
    dead = owner["cone"]
    t_kill = time.monotonic()
    os.kill(pids[dead], signal.SIGKILL)
    if until(10, f"HAProxy marks {dead} down", lambda: node_states(env, P).get(dead, "").startswith("DOWN")):
        log(f"{dead} marked down {time.monotonic() - t_kill:.2f} s after SIGKILL (configured: within 2 s)")
    st, h, body = request(P, "GET", f"/v1/volumes/cone/renders/{rids['cone']}")
    check(st == 404 and json.loads(body).get("code") == "render_unknown" and h.get("x-isocast-node") != dead,
          f"old render id on {h.get('x-isocast-node')}: {st} {body[:80]!r}")
    until(20, "cone ready on another node", lambda: ready(P, "cone"))
    st, h, _ = request(P, "POST", "/v1/volumes/cone/renders", SCENE)
    check(st == 200 and h.get("x-isocast-node") not in (None, dead) and h.get("x-render-id") == rids["cone"],
          f"the same scene rendered again on {h.get('x-isocast-node')} ({st}), same render id")
    # The file volume: a client posts its source under the id again (the
    # node it now hashes to may not know it), then renders.
    st, h, _ = request(P, "POST", f"/v1/volumes/{vid}", {"path": "cone.nii.gz"})
    until(20, f"{vid} ready after the failover", lambda: ready(P, vid))
    st2, h2, _ = request(P, "POST", f"/v1/volumes/{vid}/renders", SCENE)
    check(st in (200, 202) and st2 == 200 and h2.get("x-isocast-node") not in (None, dead),
          f"{vid} loaded again ({st}) and rendered ({st2}) on {h2.get('x-isocast-node')}")
    # The Orthanc series again: loaded from Orthanc by whichever node its id
    # now hashes to (another one if its node died).
    if series_uid:
        orthanc_volume(P, series_uid, dead=dead)
    for v in VOLUMES:
        if owner[v] != dead:
            st, h, _ = request(P, "POST", f"/v1/volumes/{v}/renders", SCENE)
            check(st == 200 and h.get("x-isocast-node") == owner[v] and h.get("x-cache") == "hit",
                  f"{v} stays on {owner[v]} (cache hit): consistent hashing moved only the dead node's volumes")

    # 3. Rolling restart (the dead node is started, the others drained and
    # restarted, one after the other) under a request loop: zero failures.
    stop = threading.Event()
    counts = {"ok": 0, "loading": 0, "failed": 0}
    errors = []

    def loop():
        i = 0
        while not stop.is_set():
            v = VOLUMES[i % len(VOLUMES)]
            i += 1
            try:
                st, _, _ = request(P, "POST", f"/v1/volumes/{v}/renders", dict(SCENE, width=16 + i % 8), timeout=20)
            except OSError as e:
                st, e_text = None, str(e)
            # 409: the volume is loading on the node it moved to (retry
            # later, as documented); anything else but 200 is a failure.
            if st == 200:
                counts["ok"] += 1
            elif st == 409:
                counts["loading"] += 1
            else:
                counts["failed"] += 1
                errors.append(st if st is not None else e_text)
            time.sleep(0.02)

    t = threading.Thread(target=loop)
    t.start()
    t_rr = time.monotonic()
    r = cluster("rolling-restart", "--port", str(P), env=env)
    stop.set()
    t.join(30)
    check(r.returncode == 0, f"cluster.sh rolling-restart ({time.monotonic() - t_rr:.1f} s) {r.stderr.strip()}")
    check(counts["failed"] == 0 and counts["ok"] > 0,
          f"request loop through the rolling restart: {counts} {errors[:5]}")
    r = cluster("status", "--port", str(P), env=env)
    nodes = json.loads(r.stdout)["nodes"] if r.returncode == 0 else []
    check(len(nodes) == 3 and all(isinstance(n["pid"], int) and n["pid"] != pids[n["name"]] for n in nodes),
          f"every node runs with a new pid: {r.stdout.strip()}")
    check(all(n["state"] == "UP" for n in nodes), "HAProxy sees every node up")
    # Every node restarted with empty memory: the Orthanc series is loaded
    # from Orthanc again by the node it hashes to.
    if series_uid:
        orthanc_volume(P, series_uid)


if __name__ == "__main__":
    sys.exit(main())
