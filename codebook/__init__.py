"""patchvote.codebook: RGB-D patches, their descriptors, and the codebook built from rendered views.

    from codebook import Codebook, build
    build.main({}, {5: "out/views/obj_000005"}, "out/codebook")   # the build stage -> Path
    cb = Codebook.open("out/codebook")
    hits = cb.search(features, k=3)          # (Q, F) float32 unit features -> Hits, nearest first

* :mod:`codebook.build`: the build stage (``codebook build``: views or meshes in, a codebook folder
  out), its inputs and ids in :mod:`codebook.inputs`, one object's entries in :mod:`codebook.entries`,
  the shard files in :mod:`codebook.shard`, the faiss index in :mod:`codebook.index`, the manifest in
  :mod:`codebook.manifest`; ``merge`` and ``remove`` in :mod:`codebook.maintain`, ``verify`` in
  :mod:`codebook.verify`.
* :mod:`codebook.search`: :class:`Codebook` (a codebook opened and checked, k-nearest search of it).
* :mod:`codebook.patches`: scale-invariant RGB-D patches (``extract_patches``, ``grid_centres``,
  ``foreground_centres``, ``centre_points``).
* :mod:`codebook.votes`: local votes of rendered-view patches (``view_votes``) and global votes of
  scene patches (``global_votes``).
* :mod:`codebook.descriptors`: the descriptor interface (``encode`` / ``decode`` / ``reconstruct``),
  ``make_descriptor``, ``save_descriptor`` / ``load_descriptor`` (safetensors; ``load_descriptor()``
  gives the shipped default, the unseen-object CAE-128), the codebook's record of a descriptor
  (``descriptor_record``); models in
  :mod:`codebook.cae`, :mod:`codebook.ae`, :mod:`codebook.pca`.
* :mod:`codebook.pool`: random training patches cut from BOP scenes and rendered views;
  :mod:`codebook.pairs`: scene patches paired with the view patches of the same surface points;
  :mod:`codebook.train`: the training stage (Adam, augmentations, the metric loss of
  :mod:`codebook.metric`, resumable checkpoints of :mod:`codebook.checkpoint`);
  :mod:`codebook.picture`: patch pictures (inputs over reconstructions); :mod:`codebook.cli`: the commands.

``Codebook`` and ``build`` are imported on first use (``import codebook`` alone imports nothing).
"""

_LAZY = {"Codebook": ("codebook.search", "Codebook"), "build": ("codebook.build", None)}
__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        import importlib
        module, attr = _LAZY[name]
        value = importlib.import_module(module)
        value = value if attr is None else getattr(value, attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'codebook' has no attribute {name!r}")


def __dir__() -> list:
    return sorted(set(globals()) | set(_LAZY))
