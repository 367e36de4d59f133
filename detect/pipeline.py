"""The detector: one RGB-D frame and a codebook in, detections with 6D poses out.

    from codebook import Codebook
    from detect import Detector, detect
    det = Detector(Codebook.open("out/cb"))              # loads the descriptor and the models once
    found = det(rgb, depth, K, objects=None)             # list[Detection], best first
    found = detect(rgb, depth, K, "out/cb", objects=[5], preset="paper")

Stages (paper, section 3; every value in :data:`DEFAULTS`, the paper's in ``PRESETS['paper']``):
sampling (grid of ``step`` px, no depth skipped, the dominant plane skipped: :mod:`detect.sampling`) -> patches and unit features -> k nearest
codebook entries of distinct view patches -> votes below ``tau`` weighted ``exp(-d / weight_scale)``, corrected for the
viewing ray -> vote filtering and mean shift (:mod:`detect.filtering`) -> ``hypotheses`` modes
(every object's strongest, then every object's second, ...; ``round_robin`` off: the strongest
over all objects, as the paper), each also turned ``turns - 1`` times about its object's roundest
axis and tried at ``alternatives`` other rotations of its place's votes, the best of those
screened beside it (:mod:`detect.turns`, :func:`detect.filtering.rotation_alternatives`) -> ICP and verification of them together
(:mod:`detect.verification`, :mod:`detect.hypotheses`) -> overlapping detections of one object suppressed.

Conventions: rgb (H, W, 3) uint8; depth (H, W) float32 mm, 0 = none; K (3, 3) pixels; poses map
model to camera, ``x_cam = R @ x_model + t``, t in mm. What is refused at the boundary (a setting
out of range, an unusable codebook, a frame whose depth looks scaled or 8-bit, a K that does not
fit the image): :mod:`detect.checks`.
"""
from __future__ import annotations

import time

import numpy as np

from gen.conf import merge
from gen.errors import InputError
from gen.surface import SurfaceModel, sample_surface, simplified

from . import appearance, checks, filtering, sampling, turns, verification
from .hypotheses import Detection, candidates, choose, verify
from .stopwatch import Stopwatch
from .voting import cast_votes

# The sub-steps of info['profile'], ms, by stage of info['timings'] (a stage's time less its
# sub-steps' is its own small work: sampling, choosing the modes, the vote hypotheses)
PROFILE = {"patches_and_descriptor": ("cut", "encode"), "knn_and_voting": ("search", "cast_votes"),
           "verification": ("prepare_frame", "alternatives", "screen_turns", "icp", "check", "accept",
                            "silhouettes")}

DEFAULTS = {
    "step": 8,                 # px between samples
    "sampling": dict(sampling.DEFAULTS),  # the dominant plane's centres skipped (detect.sampling)
    "k": 3,                    # neighbours per sample
    # ... from k different view patches: the k * 3 nearest searched, an in-plane sibling of a nearer one
    # dropped (codebook.search; eval split AR 0.692 -> 0.716, occlusion named 0.714 -> 0.741: benchmarks/report/failures.md)
    "distinct": 3,
    "tau": 1.4,                # votes only below this feature distance (unit features: [0, 2]; benchmarks/report/detection.md)
    "weight_scale": 0.5,       # vote weight exp(-d / weight_scale) (benchmarks/report/detection.md)
    "ray_correction": True,
    "hypotheses": 16,          # modes verified per frame, over all objects (the paper, Tejani protocol: N = 5)
    "round_robin": True,       # ... taken by their rank within their object first, then by support (benchmarks/report/detection.md)
    "hypotheses_per_target": 10,  # with objects= (LineMOD protocol): modes verified per target object
    # each of those modes also tried turned about its object's roundest axis, 360 / turns apart (detect.turns;
    # eval split recall 0.735 -> 0.772, the can 0.51 -> 0.67: benchmarks/report/failures.md)
    "turns": 8,
    "turn_stride": 8,          # ... screened by a check at this pixel stride, after turn_icp_iterations of ICP
    "turn_icp_iterations": 0,  # (3 and stride 4: recall 0.786 at 2.5x the verification time); the best turn verified
    # ... rendering each object's mesh decimated further, to this many faces (gen.surface.simplified; 0: the
    # check's own mesh, gen.surface.COARSE_FACES, whose faces cover a sixteenth of a pixel at stride 8): 2,000
    # faces move every set by 0.003 or less and screen 1.3x faster; 1,000 (the fast preset) pick other turns
    # (eval split precision 0.858 -> 0.847: benchmarks/report/speed.md)
    "turn_faces": 2000,
    # ... and beside the turns, the best supported other rotations of its object's votes at its place
    # (detect.filtering.rotation_alternatives), this many, at least alternatives_deg apart (eval split
    # recall 0.797 -> 0.817, occlusion AR objects named 0.738 -> 0.763: benchmarks/report/failures.md)
    "alternatives": 4,
    "alternatives_deg": 30.0,
    "best_per_target": True,   # with objects=: report each target's best-verified pose even if rejected
    # with objects=: also verify each target's N most confident votes, near-duplicates of the modes or
    # of each other left out (:func:`detect.filtering.top_votes`; the paper's LineMOD protocol: N = 100)
    "vote_hypotheses": 0,
    "vote_hypotheses_deg": 15.0,
    # max_candidates None: as many modes per object as the hypotheses can use (:func:`candidates`)
    # modes_per_candidate 2: a second rotation at a candidate's place (LineMOD 49 -> 50 of 56, benchmarks/report/detection.md)
    "filtering": dict(filtering.DEFAULTS, max_candidates=None, modes_per_candidate=2),
    # appearance: a hypothesis whose hue agreement with the frame is below min_appearance is refused
    # (detect.appearance; the threshold chosen on the semi-real train split, benchmarks/report/failures.md)
    "verification": dict(verification.DEFAULTS, appearance="hue", min_appearance=0.1),
    "nms_fraction": 0.5,       # detections of one object closer than this share of its diameter: keep the best
    "max_detections": 20,
    "max_per_object": None,    # at most this many detections of one object, best first (None: no limit)
    "device": "cpu",
    "batch_size": 512,
}
PRESETS = {
    # the paper's values (section 3); tau and the weight as the paper gives them for raw features
    # have no meaning for unit features, so the paper preset keeps every vote (tau = 2) weighted exp(-d)
    "paper": {"step": 8, "k": 3, "distinct": 1, "turns": 1, "alternatives": 0, "tau": 2.0, "weight_scale": 1.0, "ray_correction": False, "hypotheses": 5,
              "round_robin": False,
              "sampling": {"skip_plane": False},
              "filtering": {"cell": 5, "min_votes": 3, "shift_mm": 25.0, "shift_deg": 7.0, "modes_per_candidate": 1},
              "verification": {"appearance": "off"}},   # the paper's verification looks at depth alone
    "default": {},
    # the paper's procedure for the single (LineMOD) protocol (section 4.2: one known target per frame,
    # the last filtering stage left out and the 100 most confident votes taken as hypotheses): each
    # target's 100 most confident votes verified beside its modes, k = 1, and one answer per target,
    # its best; on lm13-val 44 of 52 right against the default's 47, so not the default
    # (benchmarks/report/detection.md)
    "single-protocol": {"vote_hypotheses": 100, "k": 1, "max_per_object": 1},
    "fast": {"step": 12, "hypotheses": 8, "hypotheses_per_target": 5, "turn_faces": 1000,
             "verification": {"icp_iterations": 5, "stride": 3}},
}
PRESET_ALIASES = {"linemod-protocol": "single-protocol"}   # old name -> preset, still accepted


def preset_name(name: str) -> str:
    """The preset ``name`` means: a key of :data:`PRESETS` (an old name of :data:`PRESET_ALIASES`
    mapped); ConfError naming the value and the presets otherwise. What runs record is this name."""
    name = PRESET_ALIASES.get(name, name)
    if name not in PRESETS:
        from gen.errors import ConfError
        raise ConfError(f"preset {name!r} is unknown; expected one of {sorted(PRESETS)}")
    return name


def preset_from_flag(text: str) -> str:
    """``--preset``'s ``type=``: an old name of :data:`PRESET_ALIASES` as its preset, anything else
    unchanged (argparse then checks it against ``choices=PRESETS``, which lists the current names only)."""
    return PRESET_ALIASES.get(text, text)


def resolve(preset: str = "default", **overrides) -> dict:
    """DEFAULTS, then the preset (:func:`preset_name`), then the overrides (one merge: unknown keys
    are named), every value checked against its rule (:data:`detect.checks.RULES`: ConfError naming
    the dotted key and value)."""
    return checks.check_conf(merge(merge(DEFAULTS, PRESETS[preset_name(preset)], "detect"), overrides, "detect"))


def object_model(codebook, oid: int) -> SurfaceModel:
    """The surface sample of object ``oid``'s mesh, found from the codebook's record of its source
    (:func:`codebook.verify.object_mesh`: a mesh file, or the views folder's prepared ``model.npz``)
    and checked against it: InputError naming the object and the file when its sha256 or its diameter
    differ from what the manifest recorded at the build (views re-rendered with another mesh)."""
    from codebook.verify import check_diameter, load_mesh, object_mesh

    p = object_mesh(codebook.folder, codebook.manifest, oid)
    model = sample_surface(*load_mesh(p))
    check_diameter(codebook.folder, codebook.manifest, oid, p, model.diameter)
    return model


class Detector:
    """The descriptor, the codebook and the object models, loaded once for many frames.

    ``Detector(codebook, descriptor=None, conf=None, preset="default")``: codebook a
    :class:`codebook.search.Codebook` or its folder (str or Path); descriptor a weights file (None:
    the one the codebook records); conf overrides of :data:`DEFAULTS` (nested dicts), applied over
    the preset (a key of :data:`PRESETS`). ``det(rgb, depth, K, objects=None, info=None)`` detects in
    one frame: rgb (H, W, 3) uint8; depth (H, W) float32 (or float64) mm, 0 = no depth; K (3, 3)
    float pixels, no skew; objects None (look for every object of the codebook) or a list of obj_ids
    (look only for those, the LineMOD protocol); info None or a dict that receives what the stages
    saw (:func:`run`). Returns list[:class:`Detection`], best first (poses ``x_cam = R @ x_model + t``,
    t mm).

    Whatever would fail every frame fails here, once (InputError or ConfError): a configuration
    value out of range (:func:`resolve`), a codebook without objects or entries, an object whose
    mesh is not found or cannot be loaded (every object's model is loaded here), a descriptor
    other than the codebook's, a device that is not there. ``view_range`` (nearest, farthest) mm:
    the distances of the codebook's patch centres in their views, against which a frame's depth
    is checked (:meth:`check_frame`). ``names`` {obj_id: name}: each object's name as the codebook
    records it (``codebook build --names``, else its mesh's file stem)."""

    def __init__(self, codebook, descriptor=None, conf: dict | None = None, preset: str = "default"):
        from codebook import manifest as mf
        from codebook.descriptors import describe, load_descriptor
        from codebook.search import Codebook

        self.conf = resolve(preset, **(conf or {}))
        self.codebook = codebook if isinstance(codebook, Codebook) else Codebook.open(codebook)
        folder = self.codebook.folder
        objs = self.codebook.manifest["objects"]
        if not objs:
            raise InputError(f"codebook {folder}: holds no objects; build objects into it with 'codebook build "
                             f"--views DIR ... --out {folder}'")
        empty = sorted(set(self.codebook.objects) - set(self.codebook.ranges))
        if empty:
            raise InputError(f"codebook {folder}: objects {empty} have no entries; build them again with "
                             f"'codebook build --views DIR ... --out {folder} --replace'")
        d = self.codebook.manifest["descriptor"]
        weights = descriptor or d["weights"]
        self.descriptor = load_descriptor(weights)
        # the descriptor must be the one the codebook was built with: the manifest's record of it compared as
        # codebook build and merge compare them (architecture, F, patch, features, sha256 of the weights)
        diff = mf.differences(dict(describe(self.descriptor, weights), feature_dtype=d.get("feature_dtype")), d)
        if diff:
            raise InputError(f"descriptor {weights}: {'; '.join(diff)} (this descriptor vs the one codebook "
                             f"{folder} was built with); use the descriptor it was built with")
        if self.conf["device"] == "cuda":
            import torch
            if not torch.cuda.is_available():
                raise InputError("device 'cuda': this torch sees no CUDA GPU (torch.cuda.is_available() is False); "
                                 "use --device cpu, or install a CUDA build of torch on a machine with a GPU")
            self.descriptor = self.descriptor.to("cuda")   # encoding on the GPU; search and the rest stay on the CPU
        self._blas = None          # numpy's BLAS controller (threadpoolctl), made at the first frame
        # every object's model now: a mesh moved away or changed is one error before the first frame
        self.models: dict = {int(o): object_model(self.codebook, int(o)) for o in sorted(objs, key=int)}
        # {obj_id: ModelColours or None}: the meshes' vertex colours, for the appearance check when it is on
        self.colours: dict = {} if self.conf["verification"]["appearance"] == "off" else {
            o: appearance.object_colours(self.codebook, o, m) for o, m in self.models.items()}
        # {obj_id: SurfaceModel}: each model with the mesh the turn screening renders (``turn_faces``), and
        # {obj_id: ModelColours or None} of that mesh where the screening weighs appearance
        self._screen: dict = {}
        self._screen_colours: dict = {}
        # {obj_id: detect.turns.Axis}: the axis each object's hypotheses are also verified turned about
        self.axes: dict = {} if self.conf["turns"] <= 1 else {
            o: turns.roundest_axis(m.points) for o, m in self.models.items()}
        # {obj_id: name}: the codebook's record (its mesh's file stem or codebook build --names)
        self.names: dict[int, str] = mf.object_names(self.codebook.manifest)
        # the largest object's diameter (mm): no planar face of an object spreads further (detect.sampling);
        # the manifest's where it records them, else the models'
        self.largest_diameter = max(float(r["diameter"]) if "diameter" in r else self.models[int(o)].diameter
                                    for o, r in objs.items())
        z = np.asarray(self.codebook.arrays["points"][:, 2], np.float64)
        if not (np.isfinite(z).all() and z.min() > 0):
            raise InputError(f"codebook {folder}: patch centres at view distances {z.min():.4g} to {z.max():.4g} "
                             f"mm (expected finite and > 0); build the codebook again")
        self.view_range = (float(z.min()), float(z.max()))

    def model(self, oid: int) -> SurfaceModel:
        if oid not in self.models:
            self.models[oid] = object_model(self.codebook, oid)
        return self.models[oid]

    def screen_model(self, oid: int) -> SurfaceModel:
        """Object ``oid``'s model as the turn screening renders it: its decimated mesh decimated further to
        ``turn_faces`` faces (:func:`gen.surface.simplified`), made at its first use."""
        if oid not in self._screen:
            self._screen[oid] = simplified(self.model(oid), int(self.conf["turn_faces"]))
        return self._screen[oid]

    def screen_colours(self, oid: int):
        """The :class:`detect.appearance.ModelColours` (or None) of :meth:`screen_model`'s mesh (its faces
        are not the check's), made at its first use."""
        if oid not in self._screen_colours:
            same = self.screen_model(oid) is self.model(oid) and oid in self.colours   # turn_faces 0: the check's
            self._screen_colours[oid] = self.colours[oid] if same else appearance.object_colours(
                self.codebook, oid, self.screen_model(oid))
        return self._screen_colours[oid]

    def check_frame(self, rgb, depth, K) -> None:
        """Refuse a frame this detector would get wrong without a word (InputError, one line naming
        the value): rgb (H, W, 3) uint8, depth (H, W) float32/float64 mm of the same size, K (3, 3)
        fitting the image, depth finite, not negative, not 8-bit, and not scaled (its median within
        [nearest / 5, farthest * 5] of :attr:`view_range`): :func:`detect.checks.check_frame`.
        Called at the start of every detection; a caller may check a frame alone before writing."""
        checks.check_frame(rgb, depth, K, self.view_range)

    def __call__(self, rgb, depth, K, objects=None, info: dict | None = None) -> list[Detection]:
        """Detections in one frame, best first (arguments in the class docstring; InputError for a
        frame :meth:`check_frame` refuses)."""
        # numpy's BLAS on one thread while detecting: the frame's numpy matrix products are small,
        # and its idle BLAS threads spin after each, taking the cores from torch's encoder (measured:
        # patches + descriptor ~150 -> ~80 ms a frame on 2 cores). faiss keeps its own BLAS threads
        # (its exact search needs them). Restored on return.
        if self._blas is None:
            self._blas = _numpy_blas()
        with self._blas.limit(limits=1):
            return run(self, rgb, depth, K, objects, info)


def _numpy_blas():
    """A threadpoolctl controller of numpy's own BLAS library alone (none selected when numpy has none)."""
    from threadpoolctl import ThreadpoolController

    ctl = ThreadpoolController()
    mine = [lib.filepath for lib in ctl.lib_controllers if lib.user_api == "blas" and "numpy" in lib.filepath]
    return ctl.select(filepath=mine)


def check_frame(rgb, depth, K) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) uint8, depth (H, W) float32 mm, K (3, 3) float64) of a frame that passes
    :func:`detect.checks.check_frame` without a codebook's view distances (InputError otherwise)."""
    return checks.check_frame(rgb, depth, K)


def run(det: Detector, rgb, depth, K, objects=None, info: dict | None = None) -> list[Detection]:
    """Detect in one frame (see the module docstring). ``info``, if given, receives 'timings' (ms per
    stage), 'samples' (M, 2) int pixel centres used, 'skipped' (S, 2) centres without depth or
    patch, 'on_plane' (P, 2) centres skipped on the dominant plane, 'plane' (4,) float64 or None,
    'votes' (:class:`detect.voting.Votes`), 'modes', 'grids', 'hypotheses' (every verified pose
    with its check) and 'profile' (ms per sub-step, :data:`PROFILE`: the stages of 'timings' split)."""
    from codebook.patches import cut_checked
    from codebook.votes import quat_from_matrix

    c = det.conf
    rgb, depth, K = checks.check_frame(rgb, depth, K, getattr(det, "view_range", None))
    objects = None if objects is None else det.codebook.check_objects(objects)
    tm = {}
    prof = Stopwatch()
    t0 = time.perf_counter()
    smp = sampling.sample(depth, K, c["step"], c["sampling"], det.largest_diameter)
    centres = smp.centres
    tm["sampling"] = 1000 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    # the frame was validated once (check_frame): the cut reads it as it is, and returns the centres' 3D points
    with prof("cut"):
        patches, kept, pts = cut_checked(rgb, depth, K, np.asarray(centres, np.float64),
                                         float(det.codebook.manifest["descriptor"]["patch"]["metric_size_mm"]))
    with prof("encode"):
        feats = det.descriptor.encode(patches, batch_size=c["batch_size"], unit=True)
    tm["patches_and_descriptor"] = 1000 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    with prof("search"):
        hits = det.codebook.search(feats, c["k"], objects=objects, distinct=c["distinct"])
    with prof("cast_votes"):
        votes = cast_votes(pts, hits, c["tau"], c["weight_scale"], c["ray_correction"])
    tm["knn_and_voting"] = 1000 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    # the votes' rotations as quaternions, once for the mean shifts and the other rotations of the modes
    quats = quat_from_matrix(votes.rotations) if len(votes) else np.zeros((0, 4))
    modes, grids = filtering.find_modes(votes, K, depth.shape, dict(c["filtering"], max_candidates=candidates(
        c, len(objects) if objects else len(det.codebook.objects), bool(objects))), quats)
    tm["filtering"] = 1000 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    with prof("prepare_frame"):
        frame = verification.prepare_frame(depth, K, rgb)
    chosen = choose(modes, objects, c)
    n_modes = len(chosen)          # the vote hypotheses after them are single votes: no other rotations of theirs
    if objects and c["vote_hypotheses"] > 0:
        chosen += [v for o in objects for v in filtering.top_votes(
            votes, o, c["vote_hypotheses"], [m for m in chosen if m.obj_id == o], c["filtering"]["shift_mm"],
            c["vote_hypotheses_deg"])]
    # {obj_id: (3,) mm}: the model point a mode's centroid locates (its views' look-at point)
    looks_at = {o: np.asarray(det.codebook.manifest["objects"][str(o)]["centre"], np.float64)
                for o in {m.obj_id for m in chosen}}
    starts = [m.centroid - m.R @ looks_at[m.obj_id] for m in chosen]
    colours = getattr(det, "colours", {})
    if c["turns"] > 1 or c["alternatives"] > 0:
        v = c["verification"]
        # the screening ranks by confidence, which weighs the appearance only with appearance_weight > 0
        # (detect.verification.confidence): without it the colours are not compared there at all
        weigh = v["appearance"] != "off" and float(v.get("appearance_weight", 0.0)) > 0
        screen_model = getattr(det, "screen_model", det.model)
        screen_colours = getattr(det, "screen_colours", colours.get)
        look = [screen_colours(m.obj_id) for m in chosen] if weigh else None
        with prof("alternatives"):
            extra = [filtering.rotation_alternatives(votes, m, c["alternatives"], c["filtering"]["shift_mm"],
                                                     c["vote_hypotheses_deg"], c["alternatives_deg"], quats=quats)
                     if i < n_modes else [] for i, m in enumerate(chosen)]
        with prof("screen_turns"):
            chosen, starts = turns.screen([screen_model(m.obj_id) for m in chosen], chosen, starts, looks_at,
                                          det.axes, frame, c["verification"], c["turns"], c["turn_stride"],
                                          c["turn_icp_iterations"], look, extra)
    found, hyps = verify(det.model, chosen, starts, frame, objects, c, colours.get, prof)
    tm["verification"] = 1000 * (time.perf_counter() - t0)
    tm["total"] = sum(tm.values())
    if info is not None:
        info.update(timings=tm, samples=centres[kept], skipped=np.concatenate([smp.no_depth, centres[
            np.setdiff1d(np.arange(len(centres)), kept)]]), on_plane=smp.on_plane, plane=smp.plane, votes=votes,
            modes=modes, grids=grids, hypotheses=hyps, profile=prof.ms)
    return found


def detect(rgb, depth, K, codebook, objects=None, preset: str = "default", descriptor=None, info=None,
           **conf) -> list[Detection]:
    """Detections in one frame, best first, through a fresh :class:`Detector` (for many frames make one
    Detector and call it: loading the descriptor and the models is most of one call's time).

    rgb (H, W, 3) uint8; depth (H, W) float32 mm, 0 = no depth; K (3, 3) float pixels, no skew;
    codebook a :class:`codebook.search.Codebook` or its folder; objects None (every object) or a list
    of obj_ids to look for; preset a key of :data:`PRESETS`; descriptor a weights file (None: the
    codebook's); info None or a dict receiving what the stages saw (:func:`run`); ``**conf``
    overrides of :data:`DEFAULTS`. Returns list[:class:`Detection`] (R (3, 3) float64, t (3,) float64
    mm, ``x_cam = R @ x_model + t``)."""
    return Detector(codebook, descriptor, conf, preset)(rgb, depth, K, objects, info)
