"""Browser viewer of a scene bundle (viser): labelled Gaussians, input cameras, colour modes, instance list, text
queries and a legend.

The pure parts (``ViewerData``, ``ViewState``, colours, visibility, legend, framing, text queries) need no viser and
are what the tests check numerically; ``SceneViewer`` wires them to a viser server. viser is imported lazily, only
when a server is started (it is the optional ``[viewer]`` extra).

Splat precision: viser sends covariances as float16, which flushes the variances of millimetre-sized Gaussians to
subnormals. The Gaussians are therefore sent in a scaled frame (centres * k, covariances * k^2, k ~ 1 / median
scale) under a node of scale 1/k, so the browser renders exactly the PLY's covariances in the bundle's frame.
"""

from __future__ import annotations

import math
import shlex
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .drawing import instance_colors, semantic_colors
from .errors import BadInputError
from .scene import InstanceInfo, Scene

COLOR_MODES = ("rgb", "semantic", "instance", "text query")
UNLABELED_RGB = (128, 128, 128)
MATCH_RGB = (255, 120, 0)
VIEWER_INSTALL_HINT = "pip install 'siu3r[viewer]'  (or: pip install viser==1.1.1)"


def viser_available() -> bool:
    """True when the optional viser package imports (a missing or broken install both count as absent)."""
    try:
        import viser  # noqa: F401
    except ImportError:
        return False
    return True


# ------------------------------------------------------------------------------------------------ data and state
@dataclass
class ViewerData:
    """A bundle prepared for display (numpy, bundle frame = OpenCV camera frame of view 0).

    Attributes:
        centers: [N, 3] float64 Gaussian means.
        covariances: [N, 3, 3] float64, R S S^T R^T from the PLY's scales and rotations.
        rgb: [N, 3] float64 in [0, 1], the DC colour.
        opacities: [N] float64 in (0, 1).
        semantic: [N] int64 class id (0 = none).
        instance: [N] int64 instance id (0 = none).
        cov_scale: k, the factor of the scaled frame sent to the browser (see the module docstring).
    """

    bundle: Path
    scene: Scene
    centers: np.ndarray
    covariances: np.ndarray
    rgb: np.ndarray
    opacities: np.ndarray
    semantic: np.ndarray
    instance: np.ndarray
    cov_scale: float

    def instance_info(self, instance_id: int) -> InstanceInfo | None:
        return self.scene.instance(instance_id)

    def class_counts(self) -> dict[int, int]:
        """Semantic id -> Gaussian count, for the classes present (0 = unlabeled included when present)."""
        ids, counts = np.unique(self.semantic, return_counts=True)
        return {int(i): int(c) for i, c in zip(ids, counts)}

    def class_name(self, class_id: int) -> str:
        if 0 < class_id <= self.scene.class_table.num_classes:
            return self.scene.class_table.by_id(class_id).name
        return "unlabeled"


def load_viewer_data(bundle: str | Path) -> ViewerData:
    """Read a bundle and prepare its Gaussians for the viewer. Raises BadInputError for a bad bundle."""
    from .io.bundle import read_bundle

    bundle = Path(bundle)
    scene = read_bundle(bundle)
    g = scene.gaussians.detach().to("cpu")
    if len(g) == 0:
        raise BadInputError(bundle, "the scene has no Gaussians to show")
    n = len(g)
    scales = g.scales.double()
    cov = _covariances(g)
    med = float(np.median(scales.numpy()))
    big = float(scales.max())
    # k so that the median Gaussian has unit variance, but the largest stays well inside float16 (max 65504)
    k = 1.0 / max(med, 1e-12)
    k = min(k, 100.0 / max(big, 1e-12))
    return ViewerData(
        bundle=bundle,
        scene=scene,
        centers=g.means.double().numpy(),
        covariances=cov,
        rgb=np.clip(g.colors_dc.double().numpy(), 0.0, 1.0),
        opacities=g.opacities.double().numpy(),
        semantic=(g.semantic_label.numpy().astype(np.int64) if g.semantic_label is not None else np.zeros(n, np.int64)),
        instance=(g.instance_label.numpy().astype(np.int64) if g.instance_label is not None else np.zeros(n, np.int64)),
        cov_scale=float(k),
    )


def _covariances(g) -> np.ndarray:
    """[N, 3, 3] float64 covariances R diag(s^2) R^T, computed in float64 from the stored quaternions/scales."""
    q = g.quats.double().numpy()
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    r = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        1,
    )
    rs = r * g.scales.double().numpy()[:, None, :]
    return rs @ rs.transpose(0, 2, 1)


@dataclass
class ViewState:
    """What the panel currently asks for."""

    mode: str = "rgb"
    hidden_classes: set[int] = field(default_factory=set)
    hidden_instances: set[int] = field(default_factory=set)
    isolate: tuple[str, int] | None = None  # ("class", semantic id) or ("instance", instance id)
    query_text: str = ""
    query_ids: list[int] = field(default_factory=list)


def visible_mask(data: ViewerData, state: ViewState) -> np.ndarray:
    """[N] bool: Gaussians shown under the current show/hide and isolate choices."""
    keep = ~np.isin(data.semantic, sorted(state.hidden_classes)) & ~np.isin(
        data.instance, sorted(state.hidden_instances)
    )
    if state.isolate is not None:
        kind, ident = state.isolate
        keep &= (data.semantic == ident) if kind == "class" else (data.instance == ident)
    return keep


def _labels_to_rgb(colors_u8: np.ndarray, labels: np.ndarray) -> np.ndarray:
    out = colors_u8.astype(np.float64) / 255.0
    out[labels <= 0] = np.array(UNLABELED_RGB) / 255.0
    return out


def gaussian_colors(data: ViewerData, state: ViewState) -> np.ndarray:
    """[N, 3] float64 in [0, 1]: each Gaussian's colour in the current mode.

    rgb: the DC colour; semantic: the class palette; instance: the stable instance colours of the overlays;
    text query: the matched instances in orange over a dimmed grey of the rest (all grey when nothing matched).
    """
    if state.mode == "rgb":
        return data.rgb
    if state.mode == "semantic":
        return _labels_to_rgb(semantic_colors(data.semantic, data.scene.class_table), data.semantic)
    if state.mode == "instance":
        return _labels_to_rgb(instance_colors(data.instance), data.instance)
    if state.mode == "text query":
        grey = data.rgb @ np.array([0.299, 0.587, 0.114])
        out = np.repeat((0.15 + 0.35 * grey)[:, None], 3, 1)
        hit = np.isin(data.instance, state.query_ids) & (data.instance > 0)
        out[hit] = 0.35 * data.rgb[hit] + 0.65 * np.array(MATCH_RGB) / 255.0
        return out
    raise BadInputError(None, f"colour mode must be one of {', '.join(COLOR_MODES)}, not {state.mode!r}")


def legend_entries(data: ViewerData, state: ViewState) -> list[tuple[str, tuple[int, int, int]]]:
    """(label, RGB uint8) rows explaining the current colours."""
    if state.mode == "rgb":
        return []
    if state.mode == "semantic":
        rows = []
        for cid, count in sorted(data.class_counts().items()):
            col = (
                UNLABELED_RGB
                if cid <= 0
                else tuple(int(c) for c in semantic_colors(np.array([cid]), data.scene.class_table)[0])
            )
            rows.append((f"{data.class_name(cid)} ({count})", col))
        return rows
    if state.mode == "instance":
        rows = []
        for iid in sorted(int(i) for i in np.unique(data.instance)):
            if iid <= 0:
                rows.append((f"unlabeled ({int((data.instance <= 0).sum())})", UNLABELED_RGB))
                continue
            inst = data.instance_info(iid)
            name = inst.class_name if inst else "?"
            col = tuple(int(c) for c in instance_colors(np.array([iid]))[0])
            rows.append((f"#{iid} {name} ({int((data.instance == iid).sum())})", col))
        return rows
    if state.query_ids:
        names = ", ".join(
            f"#{i} {(data.instance_info(i).class_name if data.instance_info(i) else '?')}" for i in state.query_ids
        )
        return [(f'"{state.query_text}": {names}', MATCH_RGB), ("the rest", (110, 110, 110))]
    return [("no query run yet" if not state.query_text else f'"{state.query_text}": no match', (110, 110, 110))]


def legend_html(entries: list[tuple[str, tuple[int, int, int]]], mode: str) -> str:
    """The legend as small HTML (coloured swatches), escaped."""
    import html

    if mode == "rgb":
        return "<div style='font-size:0.85em'>Photo colours (DC of the SH).</div>"
    rows = "".join(
        f"<div style='display:flex;align-items:center;gap:6px;font-size:0.85em'>"
        f"<span style='display:inline-block;width:12px;height:12px;border-radius:2px;"
        f"background:rgb({r},{g},{b})'></span>{html.escape(label)}</div>"
        for label, (r, g, b) in entries
    )
    return f"<div>{rows}</div>"


def edit_command(bundle: Path, instance_id: int, op: str = "extract") -> str:
    """The ``siu3r edit`` command acting on one instance of this bundle (shell-quoted)."""
    return f"siu3r edit {op} {shlex.quote(str(bundle))} --id {int(instance_id)}"


def instance_report(data: ViewerData, instance_id: int) -> dict:
    """What clicking an instance prints: id, class, Gaussian count (as shown), and the edit commands."""
    inst = data.instance_info(instance_id)
    count = int((data.instance == instance_id).sum())
    return {
        "id": int(instance_id),
        "class": inst.class_name if inst else "unknown",
        "type": ("thing" if inst.is_thing else "stuff") if inst else "unknown",
        "gaussians": count,
        "edit": edit_command(data.bundle, instance_id, "extract"),
        "remove": edit_command(data.bundle, instance_id, "remove"),
    }


def framing_pose(
    data: ViewerData, instance_id: int, forward: np.ndarray, fov_y: float
) -> tuple[np.ndarray, np.ndarray]:
    """Camera (position, look_at) that shows a whole instance, keeping the viewing direction ``forward`` [3].

    The instance's Gaussians' 2nd-98th percentile box gives its centre and radius; the distance fits that sphere
    in the vertical field of view ``fov_y`` (radians) with a margin.
    """
    pts = data.centers[data.instance == instance_id]
    if len(pts) == 0:
        raise BadInputError(None, f"instance {instance_id} has no Gaussians")
    lo, hi = np.percentile(pts, 2, axis=0), np.percentile(pts, 98, axis=0)
    center = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-3)
    f = np.asarray(forward, np.float64)
    f = f / max(np.linalg.norm(f), 1e-12)
    dist = 1.3 * radius / math.sin(0.5 * min(max(fov_y, 0.1), 3.0))
    return center - f * dist, center


@dataclass
class QueryResult:
    text: str
    instance_ids: list[int]
    note: str


def run_text_query(data: ViewerData, text: str, encoder=None) -> QueryResult:
    """The instance(s) a sentence refers to, exactly as ``siu3r edit --text`` selects them: the bundle's recorded
    answer for that sentence when there is one, else the class-name ranking of the same text encoder."""
    from .edit import select

    text = text.strip()
    if not text:
        return QueryResult(text, [], "empty query")
    try:
        sel = select(data.scene, data.bundle, text=text, encoder=encoder)
    except BadInputError as exc:
        return QueryResult(text, [], str(exc).split(": ", 1)[-1])
    return QueryResult(text, list(sel.ids), sel.note)


def initial_view(data: ViewerData) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(position, look_at, up, vertical fov): input view 0's direction, stepped back and up by a fraction of the
    scene's median depth so that the input cameras are in sight, looking at that depth."""
    cams = data.scene.cameras
    c2w = cams.extrinsics[0].double().numpy()
    k = cams.pixel_intrinsics()[0].double().numpy()
    pos, fwd, up = c2w[:3, 3], c2w[:3, 2], -c2w[:3, 1]
    depth = max(float(np.median((data.centers - pos) @ fwd)), 0.1)
    fov_y = 2.0 * math.atan(0.5 * float(cams.heights[0]) / float(k[1, 1]))
    look = pos + fwd * depth
    return pos - 0.45 * depth * fwd + 0.2 * depth * up, look, up, fov_y


# ------------------------------------------------------------------------------------------------------ the server
class SceneViewer:
    """A viser server showing one bundle. ``start()`` binds and returns the URL; ``stop()`` shuts it down.

    ``log`` receives one line per user action that prints something (instance clicked, query run).
    """

    def __init__(
        self,
        data: ViewerData,
        host: str = "127.0.0.1",
        port: int = 8080,
        log: Callable[[str], None] | None = None,
        encoder=None,
    ):
        self.data = data
        self.host = host
        self.port = port
        self.log = log or (lambda _m: None)
        self.encoder = encoder
        self.state = ViewState()
        self._lock = threading.RLock()
        self.server = None
        self._splats = None
        self._gui: dict = {}

    # -- lifecycle
    def start(self) -> str:
        import viser

        self.server = viser.ViserServer(host=self.host, port=self.port, label="siu3r", verbose=False)
        self._build_scene()
        self._build_gui()
        return self.url

    @property
    def bound_port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.bound_port}"

    def stop(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None

    # -- scene
    def _build_scene(self) -> None:
        import viser.transforms as vtf

        d, s = self.data, self.server
        pos, look, up, fov = initial_view(d)
        s.scene.set_up_direction(tuple(float(v) for v in up))
        s.initial_camera.position = tuple(float(v) for v in pos)
        s.initial_camera.look_at = tuple(float(v) for v in look)
        s.initial_camera.up = tuple(float(v) for v in up)
        s.initial_camera.fov = float(fov)
        k = d.cov_scale
        self._splats = s.scene.add_gaussian_splats(
            "/scene/gaussians",
            centers=(d.centers * k).astype(np.float32),
            covariances=(d.covariances * k * k).astype(np.float32),
            rgbs=d.rgb.astype(np.float32),
            opacities=d.opacities[:, None].astype(np.float32),
            scale=1.0 / k,
        )
        cams = d.scene.cameras
        kpx = cams.pixel_intrinsics().double().numpy()
        extent = float(np.linalg.norm(np.percentile(d.centers, 95, 0) - np.percentile(d.centers, 5, 0)))
        views = {v.name: v for v in d.scene.views}
        names = d.scene.view_names or [f"view{i}" for i in range(len(cams))]
        self._frustums = []
        for i in range(len(cams)):
            c2w = cams.extrinsics[i].double().numpy()
            w, h = int(cams.widths[i]), int(cams.heights[i])
            view = views.get(names[i]) if i < len(names) else None
            img = None if view is None else np.clip(np.round(view.rgb * 255), 0, 255).astype(np.uint8)
            fr = s.scene.add_camera_frustum(
                f"/cameras/{names[i] if i < len(names) else i}",
                fov=2.0 * math.atan(0.5 * h / kpx[i, 1, 1]),
                aspect=w / h,
                scale=max(0.03 * extent, 1e-3),
                thickness=max(0.002 * extent, 1e-4),
                color=(40, 90, 200),
                image=img,
                wxyz=vtf.SO3.from_matrix(c2w[:3, :3]).wxyz,
                position=c2w[:3, 3],
            )
            fr.on_click(self._go_to_camera(i))
            self._frustums.append(fr)

    def _go_to_camera(self, i: int):
        def cb(event) -> None:
            c2w = self.data.scene.cameras.extrinsics[i].double().numpy()
            pos, fwd = c2w[:3, 3], c2w[:3, 2]
            depth = float(np.median((self.data.centers - pos) @ fwd))
            for client in self.server.get_clients().values():
                with client.atomic():
                    client.camera.position = pos
                    client.camera.look_at = pos + fwd * max(depth, 0.1)

        return cb

    def refresh(self) -> None:
        """Push colours and visibility of the current state to the browser, and update the legend."""
        with self._lock:
            d = self.data
            mask = visible_mask(d, self.state)
            colors = gaussian_colors(d, self.state)
            k = d.cov_scale
            if mask.any():
                self._splats.set_gaussians(
                    (d.centers[mask] * k).astype(np.float32),
                    (d.covariances[mask] * k * k).astype(np.float32),
                    colors[mask].astype(np.float32),
                    d.opacities[mask, None].astype(np.float32),
                )
                self._splats.visible = True
            else:
                self._splats.visible = False
            if "legend" in self._gui:
                self._gui["legend"].content = legend_html(legend_entries(d, self.state), self.state.mode)
                self._gui["shown"].content = f"{int(mask.sum())} of {len(mask)} Gaussians shown"

    # -- panel
    def _build_gui(self) -> None:
        gui, d = self.server.gui, self.data
        with gui.add_folder("Display"):
            mode = gui.add_dropdown("Colour by", COLOR_MODES, initial_value="rgb")
            cams = gui.add_checkbox("Cameras", initial_value=True)
            self._gui["shown"] = gui.add_markdown(f"{len(d.centers)} of {len(d.centers)} Gaussians shown")
        self._gui["mode"] = mode

        @mode.on_update
        def _(_e) -> None:
            self.set_mode(mode.value)

        @cams.on_update
        def _(_e) -> None:
            for fr in self._frustums:
                fr.visible = cams.value

        with gui.add_folder("Legend"):
            self._gui["legend"] = gui.add_html(legend_html([], "rgb"))

        with gui.add_folder("Text query"):
            recorded = [q.text for q in d.scene.text_queries]
            if recorded:
                rec = gui.add_dropdown("Recorded", ["(choose)"] + recorded, initial_value="(choose)")

                @rec.on_update
                def _(_e) -> None:
                    if rec.value != "(choose)":
                        self.query(rec.value)

            text = gui.add_text("Sentence", initial_value="")
            run = gui.add_button("Run query")
            self._gui["query_result"] = gui.add_markdown("")

            @run.on_click
            def _(_e) -> None:
                self.query(text.value)

        with gui.add_folder("Classes"):
            for cid, count in sorted(d.class_counts().items()):
                cb = gui.add_checkbox(f"{d.class_name(cid)} ({count})", initial_value=True)
                cb.on_update(self._toggle("class", cid, cb))

        with gui.add_folder("Instances"):
            self._gui["selected"] = gui.add_markdown("Click an instance to frame it.")
            for iid in sorted(int(i) for i in np.unique(d.instance) if i > 0):
                inst = d.instance_info(iid)
                label = f"#{iid} {inst.class_name if inst else '?'} ({int((d.instance == iid).sum())})"
                btn = gui.add_button(label)
                btn.on_click(self._clicked(iid))
                cb = gui.add_checkbox(f"show #{iid}", initial_value=True)
                cb.on_update(self._toggle("instance", iid, cb))

        with gui.add_folder("Isolate"):
            options = (
                ["(everything)"]
                + [f"class {d.class_name(c)}" for c in sorted(d.class_counts()) if c > 0]
                + [
                    f"#{i} {(d.instance_info(i).class_name if d.instance_info(i) else '?')}"
                    for i in sorted(int(i) for i in np.unique(d.instance) if i > 0)
                ]
            )
            iso = gui.add_dropdown("Show only", options, initial_value="(everything)")

            @iso.on_update
            def _(_e) -> None:
                self.set_isolate(_parse_isolate(d, iso.value))

        self.refresh()

    def _toggle(self, kind: str, ident: int, checkbox):
        def cb(_e) -> None:
            with self._lock:
                hidden = self.state.hidden_classes if kind == "class" else self.state.hidden_instances
                (hidden.discard if checkbox.value else hidden.add)(ident)
            self.refresh()

        return cb

    def _clicked(self, iid: int):
        def cb(_e) -> None:
            self.select_instance(iid)

        return cb

    # -- actions (also used by the CLI and tests)
    def set_mode(self, mode: str) -> None:
        if mode not in COLOR_MODES:
            raise BadInputError(None, f"colour mode must be one of {', '.join(COLOR_MODES)}")
        with self._lock:
            self.state.mode = mode
        if "mode" in self._gui and self._gui["mode"].value != mode:
            self._gui["mode"].value = mode
        self.refresh()

    def set_isolate(self, isolate: tuple[str, int] | None) -> None:
        with self._lock:
            self.state.isolate = isolate
        self.refresh()

    def select_instance(self, iid: int) -> dict:
        """Frame instance ``iid`` in every connected browser and print its summary and edit command."""
        rep = instance_report(self.data, iid)
        for client in self.server.get_clients().values():
            cam = client.camera
            fwd = np.asarray(cam.look_at) - np.asarray(cam.position)
            pos, look = framing_pose(self.data, iid, fwd, float(cam.fov))
            with client.atomic():
                cam.position = pos
                cam.look_at = look
        line = (
            f"instance {rep['id']}: {rep['class']} ({rep['type']}), {rep['gaussians']} Gaussians; edit: {rep['edit']}"
        )
        if "selected" in self._gui:
            self._gui["selected"].content = (
                f"**#{rep['id']} {rep['class']}** ({rep['type']}), "
                f"{rep['gaussians']} Gaussians  \n`{rep['edit']}`  \n`{rep['remove']}`"
            )
        self.log(line)
        return rep

    def query(self, text: str) -> QueryResult:
        """Run a text query and show its match in the "text query" colour mode."""
        res = run_text_query(self.data, text, self.encoder)
        with self._lock:
            self.state.query_text, self.state.query_ids = res.text, res.instance_ids
        desc = ", ".join(f"#{i}" for i in res.instance_ids) or "nothing"
        if "query_result" in self._gui:
            self._gui["query_result"].content = f'"{res.text}" -> {desc}  \n{res.note}'
        self.log(f'text "{res.text}" -> {desc} ({res.note})')
        self.set_mode("text query")
        if res.instance_ids:  # bring the match into view
            self.select_instance(res.instance_ids[0])
        return res


def _parse_isolate(data: ViewerData, value: str) -> tuple[str, int] | None:
    if value.startswith("class "):
        name = value[len("class ") :]
        info = data.scene.class_table.by_name(name)
        return ("class", info.id) if info else None
    if value.startswith("#"):
        return ("instance", int(value[1:].split()[0]))
    return None
