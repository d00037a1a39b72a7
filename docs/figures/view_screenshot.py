"""A screenshot of Rerun's web viewer showing one situation of a ``groundling view`` recording, in
headless Chromium (software WebGL: SwiftShader), for machines without a display or a GPU.

    .venv/bin/python docs/figures/view_screenshot.py REC.rrd OUT.png [--situation K] [--wait 900]
        [--every 60] [--size 1600 1000] [--cloud-only]

1. A copy of the recording is written with the situations up to ``K`` (the last when not given)
   and, of the point-cloud entities (``scene/cloud``, ``scene/objects/*``), situation ``K`` only
   (a software-rendered viewer loads a few MB in minutes, not a whole demo's), with the view's
   layout (:func:`deploy.view.blueprint`; ``--cloud-only``: the cloud's 3D view alone) looking
   from behind the camera, the layout first and the chunks merged (``rerun rrd optimize``).
2. That copy is served over HTTP (with a CORS header), Rerun's web viewer
   (``rerun.serve_web_viewer``) on another port, and the page
   ``<viewer>/?url=<the copy>&renderer=webgl`` opened in ``chromium --headless=new`` with WebGL2
   on SwiftShader (``--use-angle=swiftshader --enable-unsafe-swiftshader``).
3. Chromium is driven over the DevTools protocol on a pipe (``--remote-debugging-pipe``: no
   websocket client needed): ``Page.captureScreenshot`` every ``--every`` s of real time until
   ``--wait`` s, each kept as ``OUT-<s>s.png``; the last is copied to ``OUT``. Pick the one
   that shows what is wanted: the viewer gives no sign that it has loaded everything.
"""

from __future__ import annotations

import argparse
import base64
import functools
import http.server
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

HEAVY = ("/scene/cloud", "/scene/objects/shape", "/scene/objects/color")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def trimmed_copy(src: Path, dst: Path, situation: int | None, cloud_only: bool) -> int:
    """Write ``dst``: ``src`` up to ``situation`` with the clouds of that situation only, and the
    view's blueprint; returns the situation kept."""
    import rerun as rr
    import rerun.blueprint as rrb
    from rerun.chunk import RrdReader

    from deploy.view import blueprint

    def situations(chunk) -> list[int]:
        batch = chunk.to_record_batch()
        return batch.column("situation").to_pylist() if "situation" in batch.schema.names else []

    chunks = [c for c in RrdReader(src).stream() if not c.is_empty]
    if situation is None:
        situation = max(max(situations(c)) for c in chunks if c.entity_path == "/scene/cloud" and situations(c))
    # Behind and above the camera (clouds in its optical frame: x right, y down, z forward).
    eye = rrb.EyeControls3D(position=(0.0, -0.35, -0.25), look_target=(0.0, 0.1, 0.8), eye_up=(0.0, -1.0, 0.0))
    boxes = [c for c in chunks if c.entity_path == "/scene/boxes" and situation in situations(c)]
    objects_eye = None
    if boxes:  # the objects' views look at the situation's first object from nearer
        batch = boxes[-1].to_record_batch()
        row = batch.column("situation").to_pylist().index(situation)
        centers = batch.column("Boxes3D:centers").to_pylist()[row]
        if centers:
            cx, cy, cz = centers[0]
            objects_eye = rrb.EyeControls3D(position=(cx, cy - 0.25, cz - 0.3), look_target=(cx, cy, cz),
                                            eye_up=(0.0, -1.0, 0.0))
    if cloud_only:
        layout = rrb.Blueprint(rrb.Spatial3DView(origin="/scene", contents=["/scene/cloud", "/scene/boxes"],
                                                 name="cloud by segment", eye_controls=eye), collapse_panels=True)
    else:
        layout = blueprint(eye, objects_eye)
    rec = rr.RecordingStream("groundling")
    rec.save(str(dst))
    # The layout first, then the situation's clouds, then the rest: the viewer draws what has come
    # while it loads, and a software-rendered one loads slowly.
    rr.send_blueprint(layout, recording=rec)
    kept = []
    for c in chunks:
        sits = situations(c)
        if sits and (min(sits) > situation or (c.entity_path in HEAVY and situation not in sits)):
            continue
        if cloud_only and c.entity_path not in (*HEAVY, "/scene/boxes"):
            continue
        kept.append(c)
    first = [c for c in kept if c.is_static or c.entity_path in HEAVY or c.entity_path == "/scene/boxes"]
    rec.send_chunks(first + [c for c in kept if not any(c is f for f in first)])
    rec.flush()
    return situation


class DevTools:
    """Chromium's DevTools protocol over ``--remote-debugging-pipe`` (fd 3 in, fd 4 out; JSON
    messages ended by NUL)."""

    def __init__(self, args: list[str], log):
        to_chrome_r, self._w = os.pipe()
        self._r, from_chrome_w = os.pipe()

        def fds():  # in the child: its fds 3 and 4 become the pipe ends
            a, b = os.dup(to_chrome_r), os.dup(from_chrome_w)
            os.dup2(a, 3)
            os.dup2(b, 4)

        self.proc = subprocess.Popen(args + ["--remote-debugging-pipe"], preexec_fn=fds, close_fds=False,
                                     stdout=log, stderr=log)
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buf = b""
        self._n = 0

    def _recv(self) -> dict:
        while b"\0" not in self._buf:
            data = os.read(self._r, 1 << 20)
            if not data:
                raise RuntimeError("chromium closed the DevTools pipe")
            self._buf += data
        msg, self._buf = self._buf.split(b"\0", 1)
        return json.loads(msg)

    def call(self, method: str, session: str | None = None, **params) -> dict:
        self._n += 1
        msg = {"id": self._n, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        while True:
            m = self._recv()
            if m.get("id") == self._n:
                if "error" in m:
                    raise RuntimeError(f"{method}: {m['error']}")
                return m["result"]

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("recording", type=Path)
    p.add_argument("out", type=Path)
    p.add_argument("--situation", type=int, default=None, help="the situation shown (default: the last)")
    p.add_argument("--wait", type=float, default=900.0, help="seconds of real time before the last capture")
    p.add_argument("--every", type=float, default=60.0, help="seconds between captures")
    p.add_argument("--size", type=int, nargs=2, default=(1600, 1000), metavar=("W", "H"))
    p.add_argument("--cloud-only", action="store_true", help="the cloud's 3D view alone")
    p.add_argument("--chromium", default=shutil.which("chromium") or "chromium")
    args = p.parse_args(argv)
    import rerun as rr

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        k = trimmed_copy(args.recording, tmp / "trimmed.rrd", args.situation, args.cloud_only)
        # Thousands of small chunks (a joint chunk per entity per message) load far slower than
        # a few large ones: Rerun's own compaction merges them.
        subprocess.run([sys.executable, "-m", "rerun", "rrd", "optimize", str(tmp / "trimmed.rrd"),
                        "-o", str(tmp / "shot.rrd")], check=True, capture_output=True)
        print(f"situation {k}: {(tmp / 'shot.rrd').stat().st_size / 1e6:.1f} MB", file=sys.stderr, flush=True)

        class CORS(http.server.SimpleHTTPRequestHandler):
            def end_headers(self):
                self.send_header("Access-Control-Allow-Origin", "*")
                super().end_headers()

            def log_message(self, *a):
                pass

        http_port, web_port = free_port(), free_port()
        server = http.server.ThreadingHTTPServer(("127.0.0.1", http_port), functools.partial(CORS, directory=tmp))
        threading.Thread(target=server.serve_forever, daemon=True).start()
        rr.serve_web_viewer(web_port=web_port, open_browser=False)
        # The viewer's server takes SIGINT; stop on it and on SIGTERM here, closing Chromium.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: sys.exit(1))
        url = f"http://127.0.0.1:{web_port}/?url=http://127.0.0.1:{http_port}/shot.rrd&renderer=webgl"
        w, h = args.size
        log = open(args.out.with_suffix(".chromium.log"), "wb")
        chrome = DevTools([args.chromium, "--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
                           "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                           "--ignore-gpu-blocklist", "--disable-crash-reporter", "--disable-breakpad", f"--window-size={w},{h}",
                           f"--user-data-dir={tmp / 'profile'}", "about:blank"], log)
        try:
            target = chrome.call("Target.createTarget", url="about:blank")["targetId"]
            session = chrome.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
            chrome.call("Emulation.setDeviceMetricsOverride", session, width=w, height=h, deviceScaleFactor=1,
                        mobile=False)
            chrome.call("Page.navigate", session, url=url)
            t0 = time.monotonic()
            last = None
            while time.monotonic() - t0 < args.wait:
                time.sleep(min(args.every, max(0.0, args.wait - (time.monotonic() - t0))))
                shot = chrome.call("Page.captureScreenshot", session, format="png")
                last = args.out.with_name(f"{args.out.stem}-{time.monotonic() - t0:.0f}s.png")
                last.write_bytes(base64.b64decode(shot["data"]))
                print(f"{time.monotonic() - t0:.0f} s: {last}", file=sys.stderr, flush=True)
            if last is not None:
                shutil.copyfile(last, args.out)
        finally:
            chrome.close()
            server.shutdown()
            log.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
