"""`siu3r download` / `siu3r models` against loopback mocks: a Hugging Face Hub (the endpoints huggingface_hub calls
for repo info, tree listings and file downloads) and a plain HTTP server with Range support, both on 127.0.0.1.

The second half injects faults (issue 26): interruption at every step (real subprocesses, SIGKILL / SIGINT), a
moving `main`, 503 bursts, 429 with Retry-After, stalls, two processes at once, full disks (a real small tmpfs where
the machine allows it, else an injected ENOSPC), the manual route, deterministic conversion, the manifest check on
load."""

from __future__ import annotations

import hashlib
import io
import json
import os
import pty
import select
import shutil
import signal
import socket
import subprocess
import sys
import tarfile
import threading
import time
import types
import urllib.parse
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import run_cli

REPO_ID = "insomnia7/SIU3R"
COMMIT = "0123456789abcdef0123456789abcdef01234567"


def _git_sha1(data: bytes) -> str:
    return hashlib.sha1(f"blob {len(data)}\0".encode() + data).hexdigest()


class _Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"

    def log_message(self, *args):  # keep pytest output clean
        pass

    def _send(self, code: int, body: bytes = b"", headers: dict | None = None, head: bool = False) -> None:
        self.send_response(code)
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if not head:
            self.wfile.write(body)

    def _json(self, obj) -> None:
        self._send(200, json.dumps(obj).encode(), {"Content-Type": "application/json"})

    def do_HEAD(self):
        self._serve_file(head=True)

    def _fault(self, key: str, head: bool = False) -> bool:
        """Answer with the next injected failure for ``key`` (a file's repo path, or "api"), if any is queued."""
        queue = self.server.faults.get(key)
        if not queue:
            return False
        code, headers = queue.pop(0)
        self._send(code, b'{"error": "injected"}', headers or {}, head=head)
        return True

    def do_GET(self):
        srv = self.server
        srv.log.append(("GET", self.path, self.headers.get("Range"), self.headers.get("If-Range")))
        srv.times.append((time.monotonic(), self.path))
        url = urllib.parse.urlsplit(self.path)
        path = urllib.parse.unquote(url.path)
        query = urllib.parse.parse_qs(url.query)
        info = f"/api/datasets/{REPO_ID}/revision/"
        tree = f"/api/datasets/{REPO_ID}/tree/"
        if path.startswith("/api/") and self._fault("api"):
            return
        if path.startswith(info):
            return self._json({"id": REPO_ID, "sha": srv.commit, "private": False, "siblings": []})
        if path.startswith(tree):
            rest = path[len(tree) :]
            rev, _, sub = rest.partition("/")
            if rev not in (*srv.commits, "main"):
                return self._send(404, b'{"error": "revision not found"}', {"X-Error-Code": "RevisionNotFound"})
            return self._json(srv.listing(sub.strip("/"), query.get("recursive", ["false"])[0].lower() == "true"))
        self._serve_file()

    def _serve_file(self, head: bool = False) -> None:
        srv = self.server
        path = urllib.parse.unquote(urllib.parse.urlsplit(self.path).path)
        prefix = f"/datasets/{REPO_ID}/resolve/"
        if path.startswith(prefix):
            _, _, name = path[len(prefix) :].partition("/")
        elif path.startswith("/plain/"):
            name = "plain/" + path[len("/plain/") :]
        else:
            return self._send(404, b"not found", head=head)
        if name not in srv.files:
            return self._send(404, b"not found", {"X-Error-Code": "EntryNotFound", "X-Repo-Commit": COMMIT}, head=head)
        if self._fault(name, head):
            return
        data = srv.served.get(name, srv.files[name])
        etag = f'"{hashlib.sha256(srv.files[name]).hexdigest()}"'
        start = 0
        rng = self.headers.get("Range")
        if rng and (self.headers.get("If-Range") in (None, etag)):
            start = int(rng.split("=")[1].split("-")[0])
        if start >= len(data) and start:  # as real servers do: the range starts past the end
            return self._send(416, b"", {"Content-Range": f"bytes */{len(data)}"}, head=head)
        body = data[start:]
        self.send_response(206 if start else 200)
        self.send_header("ETag", etag)
        self.send_header("X-Repo-Commit", srv.commit)
        self.send_header("Accept-Ranges", "bytes")
        if start:
            self.send_header("Content-Range", f"bytes {start}-{len(data) - 1}/{len(data)}")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if head:
            return
        stall = srv.stall.get(name)
        if stall is not None and not start:
            self.wfile.write(body[:stall])
            self.wfile.flush()
            srv.sent[name] = srv.sent.get(name, 0) + stall
            srv.stalled.set()
            srv.release.wait(60)  # the client is killed meanwhile
            return
        once = srv.stall_once.pop(name, None)
        if once is not None:  # send some bytes, then go silent (the client's read timeout must fire), then hang up
            self.wfile.write(body[:once])
            self.wfile.flush()
            srv.sent[name] = srv.sent.get(name, 0) + once
            time.sleep(srv.stall_s)
            return
        rate = srv.throttle.get(name)
        if rate:
            for i in range(0, len(body), 1 << 16):
                self.wfile.write(body[i : i + (1 << 16)])
                self.wfile.flush()
                srv.sent[name] = srv.sent.get(name, 0) + len(body[i : i + (1 << 16)])
                time.sleep((1 << 16) / rate)
            return
        self.wfile.write(body)
        srv.sent[name] = srv.sent.get(name, 0) + len(body)


class MockServer(ThreadingHTTPServer):
    """A mock Hub repo (files under their repo paths) plus plain files under ``plain/``."""

    daemon_threads = True

    def __init__(self):
        super().__init__(("127.0.0.1", 0), _Handler)
        self.files: dict[str, bytes] = {}
        self.served: dict[str, bytes] = {}  # corrupt variants actually sent
        self.stall: dict[str, int] = {}
        self.stalled, self.release = threading.Event(), threading.Event()
        self.lfs: set[str] = set()
        self.log: list = []
        self.times: list = []  # (monotonic time, path) of every GET
        self.faults: dict[str, list] = {}  # repo path or "api" -> [(status, headers), ...] answered before serving
        self.stall_once: dict[str, int] = {}  # bytes sent before one silent hang-up
        self.stall_s = 2.0
        self.throttle: dict[str, float] = {}  # bytes per second
        self.sent: dict[str, int] = {}  # body bytes sent per file
        self.commit = COMMIT  # where `main` points; a test moves it
        self.commits = [COMMIT]
        self.thread = threading.Thread(target=self.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server_address[1]}"

    def add(self, path: str, data: bytes, lfs: bool | None = None) -> None:
        self.files[path] = data
        if lfs if lfs is not None else not path.endswith((".json", ".txt")):
            self.lfs.add(path)

    def listing(self, sub: str, recursive: bool) -> list[dict]:
        out, folders = [], set()
        prefix = f"{sub}/" if sub else ""
        for p, data in sorted(self.files.items()):
            if p.startswith("plain/") or not p.startswith(prefix):
                continue
            rest = p[len(prefix) :]
            if "/" in rest and not recursive:
                folders.add(prefix + rest.split("/")[0])
                continue
            if recursive:
                parts = rest.split("/")[:-1]
                folders.update(prefix + "/".join(parts[: i + 1]) for i in range(len(parts)))
            entry = {"type": "file", "oid": _git_sha1(data), "size": len(data), "path": p}
            if p in self.lfs:
                entry["lfs"] = {"oid": hashlib.sha256(data).hexdigest(), "size": len(data), "pointerSize": 134}
            out.append(entry)
        return [{"type": "directory", "oid": "0" * 40, "size": 0, "path": f} for f in sorted(folders)] + out


@pytest.fixture
def server():
    srv = MockServer()
    srv.thread.start()
    yield srv
    srv.release.set()
    srv.shutdown()
    srv.server_close()


@pytest.fixture
def env(tmp_path, server):
    """Environment of a user whose Hub is the mock: fresh SIU3R_HOME and HF_HOME, no proxy, no token."""
    e = {
        "SIU3R_HOME": str(tmp_path / "home"),
        "HF_HOME": str(tmp_path / "hf"),
        "HF_ENDPOINT": server.url,
        "SIU3R_MAST3R_URL": f"{server.url}/plain/mast3r.pth",
        "NO_PROXY": "127.0.0.1",
        "no_proxy": "127.0.0.1",
        "HF_HUB_DISABLE_TELEMETRY": "1",
        "HF_HUB_OFFLINE": "0",
        "SIU3R_CHECKPOINT": "",
        "SIU3R_DOWNLOAD_BACKOFF_S": "0.01",
        "SIU3R_DOWNLOAD_RETRIES": "4",
        "SIU3R_DOWNLOAD_TIMEOUT_S": "10",
    }
    for k in ("HF_TOKEN", "HUGGING_FACE_HUB_TOKEN", "HTTP_PROXY", "HTTPS_PROXY", "http_proxy", "https_proxy"):
        e[k] = ""
    return e


def _tiny64():
    import dataclasses

    from siu3r_core.model.configs import tiny

    return dataclasses.replace(tiny(), image_size=(64, 64))


def _registry(tmp_path: Path, **over) -> str:
    p = tmp_path / f"registry{len(list(tmp_path.glob('registry*.json')))}.json"
    p.write_text(json.dumps({"siu3r-large": {"config": _tiny64().to_dict()}, **over}))
    return str(p)


def _release_like_bytes(seed: int = 0) -> tuple[bytes, dict]:
    """A tiny SIU3R in the layout of the authors' siu3r_epoch100.ckpt: a Lightning dict with ``model.``-prefixed
    weights, an LPIPS entry and a pickled config object of a module the loading side does not have."""
    from siu3r_core.model.siu3r import SIU3R

    torch.manual_seed(seed)
    model = SIU3R(_tiny64())
    sd = {k: v for k, v in model.state_dict().items() if not k.startswith("text_referral.")}
    mod = types.ModuleType("src.config")

    class RootCfg:
        pass

    RootCfg.__module__, RootCfg.__qualname__ = "src.config", "RootCfg"
    mod.RootCfg = RootCfg
    sys.modules.update({"src": types.ModuleType("src"), "src.config": mod})
    try:
        buf = io.BytesIO()
        torch.save(
            {
                "epoch": 100,
                "state_dict": {"model." + k: v for k, v in sd.items()},
                "hyper_parameters": {"cfg": RootCfg()},
            },
            buf,
        )
    finally:
        sys.modules.pop("src", None)
        sys.modules.pop("src.config", None)
    return buf.getvalue(), sd


def _mast3r_like_bytes() -> tuple[bytes, dict]:
    """A MASt3R-style ``{"model": state_dict, "args": ...}`` for the tiny network (plus MASt3R-only keys)."""
    from siu3r_core.model.siu3r import SIU3R

    torch.manual_seed(5)
    model = SIU3R(_tiny64())
    sd, fresh = {}, {}
    for k, v in model.state_dict(keep_vars=True).items():
        if id(v) not in fresh:  # tied tensors (the DPT layer_rn aliases) stay tied, as in NAVER's files
            fresh[id(v)] = torch.randn_like(v.detach()) if v.is_floating_point() else v.detach().clone()
        if k.startswith("backbone."):
            sd[k[len("backbone.") :]] = fresh[id(v)]
        elif k.startswith("downstream_head") and ".dpt.head.4." not in k:
            sd[k] = fresh[id(v)]
    sd["mask_token"] = torch.zeros(1, 1, 128)
    sd["downstream_head1.head_local_features.fc1.weight"] = torch.zeros(3, 3)
    buf = io.BytesIO()
    torch.save({"model": sd, "args": {"model": "AsymmetricMASt3R(...)"}}, buf)
    return buf.getvalue(), sd


def _json_out(r) -> dict:
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _nothing_cached(home: Path) -> bool:
    return not home.exists() or not [p for p in home.rglob("*") if p.is_file() and not p.name.endswith(".lock")]


def test_models_lists_every_name(env):
    from siu3r_core.download import names

    doc = _json_out(run_cli("models", "--json", env=env))
    listed = {m["name"]: m for m in doc["models"]}
    assert set(listed) == set(names()) >= {"siu3r-large", "coco-seg-init", "mast3r-init", "scannet", "tiny"}
    assert listed["tiny"]["present"] and not listed["siu3r-large"]["present"]
    assert listed["siu3r-large"]["source"].endswith("insomnia7/SIU3R/blob/main/siu3r_epoch100.ckpt")
    assert listed["mast3r-init"]["source"].endswith("/plain/mast3r.pth")  # the override reaches the registry
    assert all(m["licence"] for m in doc["models"])


@pytest.mark.slow
def test_release_downloads_converts_and_is_found_by_name(env, server, tmp_path):
    from safetensors.torch import load_file

    from siu3r_core.checkpoints import read_metadata

    data, sd = _release_like_bytes()
    server.add("siu3r_epoch100.ckpt", data)
    env = {**env, "SIU3R_REGISTRY": _registry(tmp_path)}
    rec = _json_out(run_cli("download", "siu3r-large", "--json", env=env))["downloads"][0]
    assert rec["status"] == "downloaded" and rec["sha256"] == hashlib.sha256(data).hexdigest()
    assert rec["size"] == len(data) and rec["revision"] == COMMIT and rec["sha256_source"] == "hub-lfs"
    assert rec["format"] == "siu3r-lightning"
    out = Path(rec["path"])
    assert out.parent == tmp_path / "home" / "models" and read_metadata(out)["format"] == "siu3r-native"
    stored = load_file(str(out))
    for k in ("backbone.enc_blocks.0.attn.qkv.weight", "mask2former.class_predictor.weight"):
        torch.testing.assert_close(stored[k], sd[k])
    manifest = json.loads((tmp_path / "home" / "manifest.json").read_text())["entries"]["siu3r-large"]
    assert manifest["sha256"] == rec["sha256"] and manifest["etag"]
    assert not list((tmp_path / "home").rglob("*.ckpt"))  # the pickle does not stay around

    listed = {m["name"]: m for m in _json_out(run_cli("models", "--json", env=env))["models"]}
    assert listed["siu3r-large"]["present"] and listed["siu3r-large"]["where"] == str(out)
    n_get = len(server.log)
    again = _json_out(run_cli("download", "siu3r-large", "--json", env=env))["downloads"][0]
    assert again["status"] == "present" and len(server.log) == n_get  # no network once present

    from siu3r_core.io.images import write_png

    rng = np.random.default_rng(0)
    imgs = []
    for i in range(2):
        imgs.append(tmp_path / f"v{i}.png")
        write_png(imgs[-1], rng.integers(0, 255, (64, 64, 3), dtype=np.uint8))
    for extra, env2 in ((["--checkpoint", "siu3r-large"], env), ([], {**env, "SIU3R_CHECKPOINT": "siu3r-large"})):
        bundle = tmp_path / f"b{len(extra)}"
        r = run_cli(
            "infer", str(imgs[0]), str(imgs[1]), *extra, "--fov", "60", "--out", str(bundle), "--json", env=env2
        )
        assert r.returncode == 0, r.stderr
        prov = json.loads((bundle / "scene.json").read_text()) if (bundle / "scene.json").is_file() else None
        text = json.dumps(prov) if prov is not None else r.stdout
        assert str(out) in text, text[:500]


@pytest.mark.slow
def test_name_not_downloaded_says_how(env, tmp_path):
    from siu3r_core.io.images import write_png

    for i in range(2):
        write_png(tmp_path / f"v{i}.png", np.zeros((64, 64, 3), np.uint8))
    r = run_cli("infer", str(tmp_path / "v0.png"), str(tmp_path / "v1.png"), "-c", "siu3r-large", env=env)
    assert r.returncode == 2 and "`siu3r download siu3r-large`" in r.stderr
    assert [ln for ln in r.stderr.splitlines() if ln.startswith("error")] == [r.stderr.strip().splitlines()[-1]]
    r = run_cli(
        "train",
        "--config",
        "tiny",
        "--data",
        str(tmp_path),
        "--out",
        str(tmp_path / "run"),
        "--init",
        "mast3r-init",
        env=env,
    )
    assert r.returncode == 2 and "`siu3r download mast3r-init`" in r.stderr


def test_options_that_cannot_apply_are_refused_before_any_request(env, server, tmp_path):
    """The options (declared once: siu3r.options.DownloadOptions) are checked before anything is fetched: the
    mock hub sees no request at all."""
    hand = tmp_path / "hand.ckpt"
    hand.write_bytes(b"not fetched")
    cases = [
        (["siu3r-large", "--limit", "2"], "error: --scene and --limit apply to scannet only"),
        (["scannet", "--split", "test"], "error: --split must be val or train (got 'test')"),
        (["scannet", "--limit", "0"], "error: --limit must be positive (got 0)"),
        (
            ["siu3r-large", "mast3r-init", "--from", str(hand)],
            "error: --from registers one file: give exactly one NAME",
        ),
    ]
    for args, message in cases:
        r = run_cli("download", *args, env=env)
        assert r.returncode == 2 and r.stderr.strip().splitlines() == [message], r.stderr
    assert server.log == [] and hand.read_bytes() == b"not fetched"


@pytest.mark.slow
@pytest.mark.parametrize("source", ["http", "hub", "hub-moved"])
def test_killed_download_resumes_with_right_hash(env, server, tmp_path, source):
    from siu3r_core.checkpoints import load_pretrained
    from siu3r_core.model.siu3r import SIU3R

    if source == "http":
        data, sd = _mast3r_like_bytes()
        server.add("plain/mast3r.pth", data)
        key, name, fmt = "plain/mast3r.pth", "mast3r-init", "mast3r"
    else:
        data, sd = _release_like_bytes(seed=3)
        server.add("siu3r_epoch100.ckpt", data)
        key, name, fmt = "siu3r_epoch100.ckpt", "siu3r-large", "siu3r-lightning"
    env = {**env, "SIU3R_REGISTRY": _registry(tmp_path)}
    half = len(data) // 2
    assert half > 2 << 20
    server.stall[key] = half
    exe = Path(sys.executable).with_name("siu3r")
    proc = subprocess.Popen(
        [str(exe), "download", name, "--quiet"],
        env={**os.environ, **env},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
    )
    try:
        assert server.stalled.wait(60), "the download never started"
        part = next(iter((tmp_path / "home" / "downloads" / name).glob("*.part")), None)
        deadline = time.time() + 30
        while (part is None or part.stat().st_size < (half >> 20) << 20) and time.time() < deadline:
            time.sleep(0.05)
            part = part or next(iter((tmp_path / "home" / "downloads" / name).glob("*.part")), None)
        have = part.stat().st_size
        assert have > 0
        proc.send_signal(signal.SIGKILL)  # killed halfway, as by a power cut
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    del server.stall[key]
    assert not (tmp_path / "home" / "manifest.json").exists()
    if source == "hub-moved":  # a README edit upstream: `main` moves, the file (size, SHA-256) stays the same
        server.commit = "fedcba9876543210fedcba9876543210fedcba98"
        server.commits.append(server.commit)
    rec = _json_out(run_cli("download", name, "--json", env=env))["downloads"][0]
    ranges = [entry for entry in server.log if entry[2]]
    assert ranges and ranges[-1][2] == f"bytes={have}-" and ranges[-1][3]  # resumed with Range + If-Range
    assert rec["resumed_from"] == have and rec["size"] == len(data)
    assert rec["bytes_fetched"] == len(data) - have  # not a byte of the first part again
    if source == "hub-moved":
        assert rec["revision"] == server.commit and server.commit in ranges[-1][1]
    assert rec["sha256"] == hashlib.sha256(data).hexdigest() and rec["format"] == fmt
    assert not list((tmp_path / "home" / "downloads").rglob("*.part"))
    if source == "http":  # the converted init loads into a model exactly like the original .pth
        torch.manual_seed(9)
        model = SIU3R(_tiny64())
        report = load_pretrained(model, rec["path"])
        assert report.format == "mast3r" and "mask_token" in report.ignored
        torch.testing.assert_close(model.backbone.enc_blocks[0].attn.qkv.weight, sd["enc_blocks.0.attn.qkv.weight"])
        torch.testing.assert_close(model.backbone.dec_blocks2[0].mlp.fc1.bias, sd["dec_blocks2.0.mlp.fc1.bias"])


@pytest.mark.slow
def test_corrupt_file_is_refused(env, server, tmp_path):
    data, _ = _release_like_bytes()
    server.add("siu3r_epoch100.ckpt", data)
    bad = bytearray(data)
    bad[len(bad) // 2] ^= 0xFF
    server.served["siu3r_epoch100.ckpt"] = bytes(bad)  # the Hub's listing keeps the true SHA-256
    env = {**env, "SIU3R_REGISTRY": _registry(tmp_path)}
    r = run_cli("download", "siu3r-large", env=env)
    assert r.returncode == 2 and "SHA-256" in r.stderr and "refused" in r.stderr
    home = tmp_path / "home"
    assert not (home / "manifest.json").exists() and not list(home.rglob("*.safetensors"))
    assert not list(home.rglob("*.part")) and not list(home.rglob("*.ckpt"))
    # plain HTTP: a pinned hash the served bytes do not match, and a file that is not a checkpoint at all
    mast, _ = _mast3r_like_bytes()
    server.add("plain/mast3r.pth", mast)
    pinned = _registry(tmp_path, **{"mast3r-init": {"sha256": "ab" * 32}})
    r = run_cli("download", "mast3r-init", env={**env, "SIU3R_REGISTRY": pinned})
    assert r.returncode == 2 and "expected " + "ab" * 32 in r.stderr
    server.add("plain/mast3r.pth", b"<html>a login page, not a checkpoint</html>" * 100)
    r = run_cli("download", "mast3r-init", env=env)
    assert r.returncode == 2 and "not the expected checkpoint" in r.stderr
    assert not (home / "manifest.json").exists() and not list(home.rglob("*.safetensors"))


@pytest.mark.slow
def test_server_down_or_offline_exit_2_and_cache_untouched(env, tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        dead = f"http://127.0.0.1:{s.getsockname()[1]}"  # closed again below: nothing listens there
    down = {**env, "HF_ENDPOINT": dead, "SIU3R_MAST3R_URL": f"{dead}/plain/mast3r.pth"}
    cases = [
        (["siu3r-large"], down, f"{dead}/datasets/{REPO_ID}/resolve/main/siu3r_epoch100.ckpt", "--checkpoint PATH"),
        (["mast3r-init"], down, f"{dead}/plain/mast3r.pth", "--init PATH"),
        (["scannet", "--dest", str(tmp_path / "data")], down, dead, "--data DIR"),
        (["siu3r-large"], {**env, "HF_HUB_OFFLINE": "1"}, "siu3r_epoch100.ckpt", "offline"),
    ]
    for args, e, url, hint in cases:
        r = run_cli("download", *args, "--quiet", env=e)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and url in lines[0] and hint in lines[0], lines
    assert _nothing_cached(tmp_path / "home") and not (tmp_path / "data").exists()


def _serve_processed(server: MockServer, root: Path, layout: str) -> tuple[str, str]:
    """Serve a processed dataset under ``scannet/`` in the given layout; returns (val scene, decoy scene)."""
    val_scene = sorted(p.name for p in (root / "val").iterdir() if p.is_dir())[0]
    decoy_src = sorted(p for p in (root / "train").iterdir() if p.is_dir())[0]
    decoy = "scene9999_00"
    scenes = {val_scene: root / "val" / val_scene, decoy: decoy_src}
    for name in ("val_pair.json", "val_refer_pair.json", "val_refer_seg_data.json"):
        server.add(f"scannet/{name}", (root / name).read_bytes())
    members: dict[str, dict[str, bytes]] = {}
    for scene, src in scenes.items():
        files = {p.relative_to(src).as_posix(): p.read_bytes() for p in src.rglob("*") if p.is_file()}
        files["instance/0.png"] = files["panoptic/0.png"]  # in the authors' tree but never read by us
        files["iou.png"] = b"\x89PNG not needed"
        members[scene] = files
    if layout == "folders":
        for scene, files in members.items():
            for rel, data in files.items():
                server.add(f"scannet/val/{scene}/{rel}", data)
    else:

        def tar(entries: dict[str, bytes], gz: bool) -> bytes:
            buf = io.BytesIO()
            with tarfile.open(fileobj=buf, mode="w:gz" if gz else "w") as tf:
                for n, d in entries.items():
                    info = tarfile.TarInfo(n)
                    info.size = len(d)
                    tf.addfile(info, io.BytesIO(d))
                evil = tarfile.TarInfo("../../escape.txt")  # must never be written outside the dataset
                evil.size = 4
                tf.addfile(evil, io.BytesIO(b"evil"))
            return buf.getvalue()

        if layout == "scene-archives":
            for scene, files in members.items():
                server.add(f"scannet/val/{scene}.tar.gz", tar({f"{scene}/{r}": d for r, d in files.items()}, True))
        else:
            server.add(
                "scannet/val.tar", tar({f"val/{s}/{r}": d for s, f in members.items() for r, d in f.items()}, False)
            )
    return val_scene, decoy


@pytest.mark.slow
@pytest.mark.parametrize("layout", ["folders", "scene-archives", "split-archive"])
def test_scannet_subset_downloads_and_evaluates(env, server, tmp_path, synthetic_data, tiny_checkpoint, layout):
    val_scene, decoy = _serve_processed(server, synthetic_data, layout)
    dest = tmp_path / "data" / "scannet"
    r = run_cli("download", "scannet", "--split", "val", "--scene", val_scene, "--dest", str(dest), "--json", env=env)
    res = _json_out(r)["downloads"][0]
    assert res["scenes"] == [val_scene] and res["check"].startswith("ok"), res
    got = dest / "val" / val_scene
    src = synthetic_data / "val" / val_scene
    for sub in ("color", "depth", "extrinsic", "panoptic"):
        assert sorted(p.name for p in (got / sub).iterdir()) == sorted(p.name for p in (src / sub).iterdir())
    assert (got / "color" / "0.jpg").read_bytes() == (src / "color" / "0.jpg").read_bytes()
    assert (got / "iou.pt").is_file() and not (got / "instance").exists() and not (got / "iou.png").exists()
    assert not (dest / "val" / decoy).exists() and (dest / "val_pair.json").is_file()
    assert not (dest / ".siu3r-partial").exists() and not list(tmp_path.rglob("escape.txt"))
    listed = {m["name"]: m for m in _json_out(run_cli("models", "--json", env=env))["models"]}
    assert listed["scannet"]["present"] and listed["scannet"]["splits"] == {"val": 1}
    if layout != "folders":
        return
    # the fetched subset scores with `siu3r eval --split val` where eval looks by default ($SIU3R_DATA)
    out = tmp_path / "ev"
    ev = _json_out(
        run_cli(
            "eval",
            "--split",
            "val",
            "-c",
            str(tiny_checkpoint),
            "--limit",
            "1",
            "--no-text",
            "--out",
            str(out),
            "--json",
            env={**env, "SIU3R_DATA": str(dest)},
        )
    )
    assert np.isfinite(ev["psnr"]) and np.isfinite(ev["absrel"])
    assert json.loads((out / "results.json").read_text())["meta"]["pairs"] == 1
    # a corrupted file of a scene is refused and the scene is not installed
    bad = f"scannet/val/{decoy}/depth/0.png"
    server.served[bad] = b"\x00" + server.files[bad][1:]
    r = run_cli("download", "scannet", "--scene", decoy, "--dest", str(dest), env=env)
    assert r.returncode == 2 and "refused" in r.stderr and not (dest / "val" / decoy).exists()
    r = run_cli("download", "scannet", "--scene", "scene0000_99", "--dest", str(dest), env=env)
    assert r.returncode == 2 and "scene0000_99" in r.stderr


def test_listing_names_that_would_escape_the_dataset_are_refused():
    from siu3r_core.download.scannet import _safe_member, _safe_scene_name

    for bad in ("..", ".", "", "a/b", "a\\b"):
        assert not _safe_scene_name(bad)
    assert _safe_scene_name("scene0011_00")
    for bad in ("color/../../x", "/etc/passwd", "../x", ".."):
        assert _safe_member(bad) is None
    assert _safe_member("color/0.jpg") == "color/0.jpg"


# ============================================================================ faults (issue 26)
# A subprocess that runs the real CLI after patching one function: "hang" (write a flag file, then sleep until
# killed), "enospc" (raise a full-disk OSError) or "enospc-write" (file writes of the transfer fail after N bytes).
RUNNER = r"""
import errno, importlib, sys, time
mode, target, flag = sys.argv[1:4]
modname, _, attr = target.partition(":")
owner = importlib.import_module(modname)
parts = attr.split(".")
for p in parts[:-1]:
    owner = getattr(owner, p)
orig = getattr(owner, parts[-1], None)
if mode == "hang":
    def fake(*a, **k):
        open(flag, "w").write("here")
        time.sleep(600)
elif mode == "enospc":
    def fake(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")
else:
    limit = int(flag)
    written = [0]
    class Full:
        def __init__(self, fh):
            self.fh = fh
        def write(self, b):
            if written[0] + len(b) > limit:
                raise OSError(errno.ENOSPC, "No space left on device")
            written[0] += len(b)
            return self.fh.write(b)
        def __getattr__(self, n):
            return getattr(self.fh, n)
        def __enter__(self):
            return self
        def __exit__(self, *e):
            return self.fh.__exit__(*e)
    def fake(path, mode="r", *a, **k):
        fh = open(path, mode, *a, **k)
        return Full(fh) if "a" in mode or "w" in mode else fh
setattr(owner, parts[-1], fake)
from siu3r_cli.main import main
main(sys.argv[4:])
"""


def _runner(tmp_path: Path) -> Path:
    p = tmp_path / "runner.py"
    p.write_text(RUNNER)
    return p


def _popen(args: list[str], env: dict, err: Path) -> subprocess.Popen:
    """The real CLI in the background; stderr goes to ``err`` (readable while it runs)."""
    exe = Path(sys.executable).with_name("siu3r")
    return subprocess.Popen(
        [str(exe), *args],
        env={**os.environ, "OMP_NUM_THREADS": "1", **env},
        stdout=subprocess.PIPE,
        stderr=open(err, "w"),
        stdin=subprocess.DEVNULL,
        text=True,
    )


def _patched(tmp_path, mode, target, flag, args, env, wait=True):
    cmd = [sys.executable, str(_runner(tmp_path)), mode, target, str(flag), *args]
    kw = dict(
        env={**os.environ, "OMP_NUM_THREADS": "1", **env},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    if wait:
        return subprocess.run(cmd, timeout=300, **kw)
    return subprocess.Popen(cmd, **kw)


def _wait_for(pred, timeout=120.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _file_gets(server, key: str) -> list:
    return [e for e in server.log if e[1].split("?")[0].endswith("/" + key.split("/")[-1])]


@pytest.fixture
def release(server, env, tmp_path):
    data, sd = _release_like_bytes(seed=1)
    server.add("siu3r_epoch100.ckpt", data)
    return data, {**env, "SIU3R_REGISTRY": _registry(tmp_path)}


# ------------------------------------------------------------------------ interruption after the transfer
@pytest.mark.slow
@pytest.mark.parametrize(
    "point,sig",
    [
        ("siu3r_core.download.models:_convert", signal.SIGKILL),  # conversion, kill -9
        ("siu3r_core.download.models:_convert", signal.SIGINT),  # conversion, Ctrl-C
        ("siu3r_core.download.models:sha256_file", signal.SIGKILL),  # hashing the converted file
        ("siu3r_core.download.cache:Cache.put", signal.SIGKILL),  # the manifest write
    ],
)
def test_interrupted_after_transfer_rerun_fetches_nothing(server, release, tmp_path, point, sig):
    data, env = release
    flag = tmp_path / "flag"
    proc = _patched(tmp_path, "hang", point, flag, ["download", "siu3r-large"], env, wait=False)
    try:
        assert _wait_for(flag.exists), proc.communicate(timeout=5)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    if sig == signal.SIGINT:
        assert proc.returncode == 130 and "run the same command again to resume" in err, err
    raws = list((tmp_path / "home" / "downloads").rglob("siu3r_epoch100.ckpt"))
    assert raws, "the verified raw file must survive an interrupted conversion"
    n_file = len(_file_gets(server, "siu3r_epoch100.ckpt"))
    rec = _json_out(run_cli("download", "siu3r-large", "--json", env=env))["downloads"][0]
    assert rec["status"] == "downloaded" and rec["bytes_fetched"] == 0, rec
    assert len(_file_gets(server, "siu3r_epoch100.ckpt")) == n_file  # not one request for the file
    assert rec["sha256"] == hashlib.sha256(data).hexdigest()
    assert not (tmp_path / "home" / "downloads" / "siu3r-large").exists()  # raw deleted only now
    from siu3r_core.checkpoints import load_model

    load_model(rec["path"])  # a sound model


@pytest.mark.slow
def test_full_disk_during_conversion_keeps_raw_and_says_so(server, release, tmp_path):
    data, env = release
    r = _patched(tmp_path, "enospc", "siu3r_core.checkpoints:convert_checkpoint", "-", ["download", "siu3r-large"], env)
    assert r.returncode == 2 and "disk full" in r.stderr and "cannot download" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()[-1:]) == 1
    assert list((tmp_path / "home" / "downloads").rglob("siu3r_epoch100.ckpt"))
    rec = _json_out(run_cli("download", "siu3r-large", "--json", env=env))["downloads"][0]
    assert rec["status"] == "downloaded" and rec["bytes_fetched"] == 0


@pytest.mark.slow
def test_full_disk_during_transfer_is_a_full_disk_and_resumes(server, env, tmp_path):
    data, _ = _mast3r_like_bytes()
    server.add("plain/mast3r.pth", data)
    limit = (len(data) // 2 >> 20) << 20
    r = _patched(tmp_path, "enospc-write", "siu3r_core.download.transfer:open", limit, ["download", "mast3r-init"], env)
    assert r.returncode == 2 and "disk full" in r.stderr and "cannot download" not in r.stderr, r.stderr
    part = next((tmp_path / "home" / "downloads").rglob("*.part"))
    have = part.stat().st_size
    assert 0 < have <= limit
    rec = _json_out(run_cli("download", "mast3r-init", "--json", env=env))["downloads"][0]
    assert rec["resumed_from"] == have and rec["bytes_fetched"] == len(data) - have


def _can_mount_tmpfs() -> bool:
    if not shutil.which("unshare"):
        return False
    probe = subprocess.run(
        [
            "unshare",
            "-m",
            "sh",
            "-c",
            "mount -t tmpfs -o size=1m tmpfs /mnt 2>/dev/null || mount -t tmpfs -o size=1m tmpfs /tmp",
        ],
        capture_output=True,
    )
    return probe.returncode == 0


@pytest.mark.slow
def test_small_real_filesystem_is_refused_before_the_first_byte(server, env, tmp_path):
    """SIU3R_HOME on a real tmpfs smaller than raw + converted: exit 2 with the numbers, nothing fetched."""
    if not _can_mount_tmpfs():
        pytest.skip("cannot mount a tmpfs here (needs unshare -m and mount rights)")
    data, _ = _release_like_bytes(seed=4)
    server.add("siu3r_epoch100.ckpt", data)
    home = tmp_path / "small"
    home.mkdir()
    size = int(len(data) * 1.5) >> 12 << 12  # room for the raw file, not for raw + converted
    exe = Path(sys.executable).with_name("siu3r")
    env = {**env, "SIU3R_HOME": str(home), "SIU3R_REGISTRY": _registry(tmp_path)}
    script = f'mount -t tmpfs -o size={size} tmpfs "{home}" && exec "{exe}" download siu3r-large'
    r = subprocess.run(
        ["unshare", "-m", "sh", "-c", script], env={**os.environ, **env}, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2 and "not enough free space" in r.stderr, r.stderr
    assert f"{2 * len(data)} bytes" in r.stderr  # the real peak need: raw + converted
    assert not _file_gets(server, "siu3r_epoch100.ckpt")  # refused before the first byte


# ------------------------------------------------------------------------ the 416 trap and --force
@pytest.mark.slow
def test_complete_part_is_finished_without_416_and_force_restarts(server, env, tmp_path):
    data, _ = _mast3r_like_bytes()
    server.add("plain/mast3r.pth", data)
    url = f"{server.url}/plain/mast3r.pth"
    work = tmp_path / "home" / "downloads" / "mast3r-init"
    work.mkdir(parents=True)
    part = work / "mast3r.pth.part"
    part.write_bytes(data)  # a complete part whose size nobody knew in advance (a plain URL, no pinned size)
    (work / "mast3r.pth.part.json").write_text(json.dumps({"url": url}))
    rec = _json_out(run_cli("download", "mast3r-init", "--json", env=env))["downloads"][0]
    assert (
        rec["status"] == "downloaded"
        and rec["bytes_fetched"] == 0
        and rec["sha256"] == hashlib.sha256(data).hexdigest()
    )
    assert [e[2] for e in _file_gets(server, "mast3r.pth")] == [f"bytes={len(data)}-"]  # 416 -> complete
    # --force fetches again from byte 0 even with a leftover complete part there
    work.mkdir(parents=True)
    part.write_bytes(data)
    (work / "mast3r.pth.part.json").write_text(json.dumps({"url": url, "size": len(data)}))
    rec = _json_out(run_cli("download", "mast3r-init", "--force", "--json", env=env))["downloads"][0]
    assert rec["status"] == "downloaded" and rec["bytes_fetched"] == len(data)
    assert _file_gets(server, "mast3r.pth")[-1][2] is None


# ------------------------------------------------------------------------ flaky networks
@pytest.mark.slow
def test_503_bursts_429_and_stalls_are_retried(server, release, tmp_path):
    data, env = release
    server.faults["api"] = [(503, {}), (502, {})]
    server.faults["siu3r_epoch100.ckpt"] = [(503, {}), (429, {"Retry-After": "1"})]
    server.stall_once["siu3r_epoch100.ckpt"] = len(data) // 3
    server.stall_s = 8.0
    env = {**env, "SIU3R_DOWNLOAD_TIMEOUT_S": "2", "SIU3R_DOWNLOAD_RETRIES": "6"}  # a loaded CI box answers slowly
    r = run_cli("download", "siu3r-large", "--json", env=env)
    rec = _json_out(r)["downloads"][0]
    assert rec["status"] == "downloaded" and rec["sha256"] == hashlib.sha256(data).hexdigest()
    assert "HTTP 503" in r.stderr and "HTTP 429" in r.stderr and "retry" in r.stderr
    assert server.sent["siu3r_epoch100.ckpt"] == len(data)  # the stalled third was not sent again
    gets = [when for when, p in server.times if p.split("?")[0].endswith("siu3r_epoch100.ckpt")]
    assert len(gets) == 4  # 503, 429, the stalled transfer, its resume
    assert gets[2] - gets[1] >= 0.95  # Retry-After: 1 honoured (the backoff alone is about 0.01 s)
    ranges = [e[2] for e in _file_gets(server, "siu3r_epoch100.ckpt") if e[2]]
    assert ranges == [f"bytes={len(data) // 3}-"]


@pytest.mark.slow
def test_persistent_503_gives_up_with_one_line_and_keeps_the_part(server, env, tmp_path):
    data, _ = _mast3r_like_bytes()
    server.add("plain/mast3r.pth", data)
    server.faults["plain/mast3r.pth"] = [(503, {})] * 10
    r = run_cli("download", "mast3r-init", env=env)
    assert r.returncode == 2 and "gave up after 4 attempts" in r.stderr and "--init PATH" in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("error:")


# ------------------------------------------------------------------------ two processes at once
@pytest.mark.slow
def test_two_processes_one_waits_or_exits_2_never_a_corrupt_model(server, release, tmp_path):
    data, env = release
    server.stall["siu3r_epoch100.ckpt"] = len(data) // 2
    e1, e2 = tmp_path / "err1", tmp_path / "err2"
    first = _popen(["download", "siu3r-large", "--json"], env, e1)
    second = None
    try:
        assert server.stalled.wait(60)
        busy = run_cli("download", "siu3r-large", "--no-wait", env=env)
        assert busy.returncode == 2 and "another siu3r download" in busy.stderr and str(first.pid) in busy.stderr
        second = _popen(["download", "siu3r-large", "--json"], env, e2)
        assert _wait_for(lambda: "waiting for it to finish" in e2.read_text()), e2.read_text()
        del server.stall["siu3r_epoch100.ckpt"]
        server.release.set()  # the first connection drops; the first process resumes and finishes
        out1, _ = first.communicate(timeout=120)
        out2, _ = second.communicate(timeout=120)
    finally:
        for p in (first, second):
            if p is not None and p.poll() is None:
                p.kill()
    err1, err2 = e1.read_text(), e2.read_text()
    assert first.returncode == 0, err1
    assert second.returncode == 0, err2
    r1, r2 = json.loads(out1)["downloads"][0], json.loads(out2)["downloads"][0]
    assert r1["status"] == "downloaded" and r2["status"] == "present" and r2["bytes_fetched"] == 0
    from siu3r_core.checkpoints import load_model

    load_model(r1["path"])


# ------------------------------------------------------------------------ the Ctrl-C message and the cursor
@pytest.mark.slow
def test_ctrl_c_on_a_tty_restores_the_cursor_and_says_rerun_resumes(server, env, tmp_path):
    data, _ = _mast3r_like_bytes()
    server.add("plain/mast3r.pth", data)
    server.stall["plain/mast3r.pth"] = len(data) // 2
    master, slave = pty.openpty()
    exe = Path(sys.executable).with_name("siu3r")
    proc = subprocess.Popen(
        [str(exe), "download", "mast3r-init"],
        env={**os.environ, **env, "TERM": "xterm", "COLUMNS": "100"},
        stdin=subprocess.DEVNULL,
        stdout=slave,
        stderr=slave,
    )
    os.close(slave)
    out = b""
    try:
        assert server.stalled.wait(60)
        _wait_for(lambda: any((tmp_path / "home" / "downloads").rglob("*.part")))
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        deadline = time.time() + 60
        while time.time() < deadline:
            r, _, _ = select.select([master], [], [], 0.5)
            if r:
                try:
                    chunk = os.read(master, 65536)
                except OSError:
                    break
                if not chunk:
                    break
                out += chunk
            elif proc.poll() is not None:
                break
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    assert proc.returncode == 130
    text = out.decode(errors="replace")
    assert "run the same command again to resume" in text
    assert "\x1b[?25l" in text and text.rindex("\x1b[?25h") > text.rindex("\x1b[?25l"), repr(text[-400:])


# ------------------------------------------------------------------------ names in the library, the manual route
@pytest.mark.slow
def test_library_resolves_names_and_checks_the_converted_hash(server, release, tmp_path, monkeypatch):
    data, env = release
    rec = _json_out(run_cli("download", "siu3r-large", "--json", env=env))["downloads"][0]
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    import siu3r

    model, report = siu3r.load_model("siu3r-large")
    assert report.format == "native"
    pred = siu3r.Predictor("siu3r-large")
    assert str(pred.checkpoint) == rec["path"] and not pred.text_module_trained
    # a changed converted file is refused by name, in the library and in the CLI
    path = Path(rec["path"])
    raw = bytearray(path.read_bytes())
    raw[-1] ^= 0x01
    path.write_bytes(bytes(raw))
    with pytest.raises(siu3r.BadInputError, match="changed since it was downloaded"):
        siu3r.Predictor("siu3r-large")
    from siu3r_core.io.images import write_png

    for i in range(2):
        write_png(tmp_path / f"v{i}.png", np.zeros((64, 64, 3), np.uint8))
    r = run_cli(
        "infer",
        str(tmp_path / "v0.png"),
        str(tmp_path / "v1.png"),
        "-c",
        "siu3r-large",
        "--out",
        str(tmp_path / "b"),
        env=env,
    )
    assert r.returncode == 2 and "--force" in r.stderr and "changed since it was downloaded" in r.stderr


def test_conversion_is_deterministic_and_leaves_the_missing_text_module_out(tmp_path):
    from safetensors import safe_open

    from siu3r_core.checkpoints import convert_checkpoint, load_model

    data, _ = _release_like_bytes(seed=2)
    src = tmp_path / "release.ckpt"
    src.write_bytes(data)
    shas = []
    for i in range(2):
        torch.manual_seed(100 + i)  # the global RNG must not matter
        out = tmp_path / f"c{i}.safetensors"
        convert_checkpoint(src, out, _tiny64())
        shas.append(hashlib.sha256(out.read_bytes()).hexdigest())
    assert shas[0] == shas[1]
    with safe_open(str(tmp_path / "c0.safetensors"), "pt") as f:
        assert not [k for k in f.keys() if k.startswith("text_referral.")]
    a, rep = load_model(tmp_path / "c0.safetensors")
    b, _ = load_model(tmp_path / "c1.safetensors")
    assert rep.optional_missing  # absent, reported as before
    for (ka, va), (_kb, vb) in zip(a.text_referral.state_dict().items(), b.text_referral.state_dict().items()):
        assert torch.equal(va, vb), ka  # even the unused stand-in is the same every load


@pytest.mark.slow
def test_download_from_a_hand_fetched_file(server, release, tmp_path):
    data, env = release
    hand = tmp_path / "by_hand" / "siu3r_epoch100.ckpt"
    hand.parent.mkdir()
    hand.write_bytes(data)
    n_file = len(_file_gets(server, "siu3r_epoch100.ckpt"))
    rec = _json_out(run_cli("download", "siu3r-large", "--from", str(hand), "--json", env=env))["downloads"][0]
    assert rec["status"] == "registered" and rec["verified"] and rec["sha256_source"] == "hub-lfs"
    assert hand.read_bytes() == data and len(_file_gets(server, "siu3r_epoch100.ckpt")) == n_file
    listed = {m["name"]: m for m in _json_out(run_cli("models", "--json", env=env))["models"]}
    assert listed["siu3r-large"]["present"] and listed["siu3r-large"]["where"] == rec["path"]
    # a different file is refused and nothing is recorded for it
    other = tmp_path / "other.ckpt"
    other.write_bytes(_release_like_bytes(seed=7)[0])
    r = run_cli("download", "siu3r-large", "--from", str(other), env={**env, "SIU3R_HOME": str(tmp_path / "h2")})
    assert r.returncode == 2 and "SHA-256" in r.stderr and "refused" in r.stderr
    assert not (tmp_path / "h2" / "manifest.json").exists()
    # offline: converted, recorded as unverified, said so
    r = run_cli(
        "download",
        "siu3r-large",
        "--from",
        str(other),
        "--json",
        env={**env, "SIU3R_HOME": str(tmp_path / "h3"), "HF_HUB_OFFLINE": "1"},
    )
    res = _json_out(r)["downloads"][0]
    assert res["status"] == "registered" and not res["verified"] and "without a hash check" in r.stderr
    r = run_cli("download", "siu3r-large", "--from", str(tmp_path / "nope.ckpt"), env=env)
    assert r.returncode == 2 and "--from" in r.stderr and "no such file" in r.stderr


# ------------------------------------------------------------------------ scannet
@pytest.mark.slow
def test_scannet_json_first_total_announced_retries_and_offline_present(server, env, tmp_path, synthetic_data):
    val_scene, decoy = _serve_processed(server, synthetic_data, "folders")
    dest = tmp_path / "data" / "scannet"
    # a scene file that keeps failing: the run aborts, but the pair/referral JSON are already in place
    bad = sorted(p for p in server.files if p.startswith(f"scannet/val/{val_scene}/color/"))[0]
    server.faults[bad] = [(503, {})] * 10
    r = run_cli("download", "scannet", "--scene", val_scene, "--dest", str(dest), env=env)
    assert r.returncode == 2 and "gave up" in r.stderr, r.stderr
    assert (dest / "val_pair.json").read_bytes() == server.files["scannet/val_pair.json"]
    assert not (dest / "val" / val_scene).exists()
    # flaky, not dead: a burst of 503 and a 429 on files of the scene are retried
    server.faults[bad] = [(503, {}), (503, {}), (429, {"Retry-After": "0"})]
    other = sorted(p for p in server.files if p.startswith(f"scannet/val/{val_scene}/depth/"))[0]
    server.faults[other] = [(502, {})]
    r = run_cli("download", "scannet", "--scene", val_scene, "--dest", str(dest), "--json", env=env)
    res = _json_out(r)["downloads"][0]
    wanted = [
        p
        for p in server.files
        if p.startswith(f"scannet/val/{val_scene}/")
        and p.split(f"{val_scene}/")[1].split("/")[0]
        in ("color", "depth", "extrinsic", "panoptic", "intrinsic.txt", "iou.pt")
    ]
    total = sum(len(server.files[p]) for p in wanted)
    assert res["total_bytes"] == total, (res["total_bytes"], total)  # JSON already present: not counted again
    lines = r.stderr.splitlines()
    announce = next(i for i, ln in enumerate(lines) if "scenes to fetch" in ln and "bytes)" in ln)
    progress = [i for i, ln in enumerate(lines) if ln.startswith(f"{val_scene}: ") and " / " in ln]
    assert progress and announce < progress[0]  # announced before the first byte
    assert res["scenes"] == [val_scene] and res["check"].startswith("ok")
    # offline (and with the Hub down), every asked scene present: success, nothing fetched
    for e in ({**env, "HF_HUB_OFFLINE": "1"}, {**env, "HF_ENDPOINT": "http://127.0.0.1:9"}):
        r = run_cli("download", "scannet", "--scene", val_scene, "--dest", str(dest), "--json", env=e)
        res = _json_out(r)["downloads"][0]
        assert res["status"] == "present" and res["bytes"] == 0 and res["scenes"] == [val_scene]
    r = run_cli("download", "scannet", "--scene", decoy, "--dest", str(dest), env={**env, "HF_HUB_OFFLINE": "1"})
    assert r.returncode == 2  # not present: offline is still an error


def test_scannet_free_space_is_checked_before_the_first_scene_byte(server, env, tmp_path, synthetic_data, monkeypatch):
    import collections

    from siu3r_core.download import DiskFullError, download, space

    val_scene, _ = _serve_processed(server, synthetic_data, "folders")
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(space.shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 2000, 2000))
    n0 = len(server.log)
    with pytest.raises(DiskFullError, match="not enough free space") as exc:
        download("scannet", dest=tmp_path / "d", scenes=[val_scene])
    assert "2000 bytes" in str(exc.value)
    assert not [e for e in server.log[n0:] if f"/{val_scene}/" in e[1] and "/resolve/" in e[1]]


def test_retry_after_parsing_and_backoff_bounds():
    from siu3r_core.download.retry import RetryPolicy, parse_retry_after

    assert parse_retry_after("7") == 7.0 and parse_retry_after(None) is None and parse_retry_after("soon") is None
    assert 9.0 <= parse_retry_after("Wed, 21 Oct 2015 07:28:10 GMT", now=1445412480.0) <= 10.0
    pol = RetryPolicy(attempts=5, base_s=1.0, max_s=8.0)
    assert all(0.5 <= pol.delay(0, None) <= 1.0 for _ in range(20))
    assert all(pol.delay(10, None) <= 8.0 for _ in range(20)) and pol.delay(0, 30.0) == 30.0


def test_a_verified_converted_file_is_hashed_again_only_when_it_changed(tmp_path, monkeypatch):
    import hashlib

    from siu3r_core.download import resolve
    from siu3r_core.download.cache import Cache
    from siu3r_core.errors import BadInputError

    monkeypatch.setenv("SIU3R_HOME", str(tmp_path / "home"))
    model = tmp_path / "m.safetensors"
    model.write_bytes(b"x" * 1000)
    cache = Cache()
    cache.put(
        "siu3r-large",
        {"path": str(model), "converted_size": 1000, "converted_sha256": hashlib.sha256(b"x" * 1000).hexdigest()},
    )
    hashed = []
    real = resolve.sha256_file
    monkeypatch.setattr(resolve, "sha256_file", lambda p: hashed.append(p) or real(p))
    assert resolve.resolve_checkpoint("siu3r-large") == model and len(hashed) == 1
    assert resolve.resolve_checkpoint("siu3r-large") == model and len(hashed) == 1  # unchanged: no second hash
    model.write_bytes(b"y" * 1000)  # same size, new content (and mtime): hashed again, refused
    os.utime(model, ns=(1, 1))
    with pytest.raises(BadInputError, match="changed since it was downloaded"):
        resolve.resolve_checkpoint("siu3r-large")
    assert len(hashed) == 2
