"""patchvote.codebook: patches, votes and descriptors (the codebooks themselves come next).

* :mod:`codebook.patches`: scale-invariant RGB-D patches (``extract_patches``,
  ``grid_centres``, ``foreground_centres``, ``centre_points``).
* :mod:`codebook.votes`: local votes of rendered-view patches (``view_votes``) and
  global votes of scene patches (``global_votes``).
* :mod:`codebook.descriptors`: the descriptor interface (``encode`` / ``decode`` /
  ``reconstruct``), ``make_descriptor``, ``save_descriptor`` / ``load_descriptor``
  (safetensors; ``load_descriptor()`` gives the shipped CAE-128); models in
  :mod:`codebook.cae`, :mod:`codebook.ae`, :mod:`codebook.pca`.
* :mod:`codebook.pool`: random training patches cut from BOP scenes and rendered views.
* :mod:`codebook.picture`: patch pictures (inputs over reconstructions).
* :mod:`codebook.train`: the training stage (Adam, augmentations, resumable checkpoints).
"""
