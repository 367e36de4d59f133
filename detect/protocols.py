"""The evaluation protocols: one vocabulary for ``detect run``, ``detect linemod`` and ``detect eval``.

* ``single``: the LineMOD protocol. A run looks in each frame only for the objects annotated in
  it (each target's best-verified pose is reported even when rejected); evaluation takes, per
  frame and target object, the top-scoring detection of that object against the object's first
  ground-truth instance: a success rate per object.
* ``instances``: every object, every instance (the Tejani / BOP-style instance protocol). A run
  looks for every object of the codebook (or ``objects``) in every frame; evaluation matches each
  frame's detections, best first, to the ground-truth instances: precision, recall and F1.
* ``bop``: the BOP 2019 protocol. A run looks for the objects a targets file
  (``test_targets_bop19.json``) names in each of its frames; evaluation scores the average recall
  of VSD, MSSD and MSPD, and beside it the BOP 2024 6D detection average precision of MSSD and
  MSPD (every estimate, no targets: the measure of an ``instances`` run, where nothing is named).

The names used before, ``linemod`` (now ``single``) and ``all`` (now ``instances``), are still
accepted: :func:`canonical` maps them (the command lines' ``--protocol`` maps them with
:func:`from_flag` and lists only the new names), and what runs and reports record is the new name.
"""
from __future__ import annotations

from gen.errors import ConfError

PROTOCOLS = ("single", "instances", "bop")
ALIASES = {"linemod": "single", "all": "instances"}   # old name -> protocol
DEFAULT = "instances"                                 # of detect run, detect linemod and detect eval

_HELP = {
    "run": "what is looked for in a frame: single (the LineMOD protocol): only the objects annotated in it; "
           "instances: every object (or those of --objects), any number of instances; bop: the objects the "
           "--targets file names for it",
    "eval": "how detections are scored: single (the LineMOD protocol): the top detection of each target object, "
            "a success rate per object; instances: every instance visible at least --min-visib, precision, "
            "recall and F1; bop: BOP 2019 average recall of VSD, MSSD and MSPD (needs the depth images) and, "
            "beside it, BOP 2024 6D detection average precision of MSSD and MSPD",
}


def help_text(stage: str) -> str:
    """The ``--protocol`` help of ``detect run`` / ``detect linemod`` (stage 'run') or ``detect eval``
    ('eval'): the three protocols and the default."""
    return f"{_HELP[stage]} (default {DEFAULT})"


def from_flag(text: str) -> str:
    """``--protocol``'s ``type=``: an old name of :data:`ALIASES` as its protocol, anything else
    unchanged (argparse applies the type before it checks ``choices=PROTOCOLS``, so an old name is
    accepted without being listed, and an unknown one is refused naming the choices)."""
    return ALIASES.get(text, text)


def canonical(name: str | None) -> str:
    """The protocol ``name`` means: one of :data:`PROTOCOLS` (an alias of :data:`ALIASES` mapped,
    None the :data:`DEFAULT`); ConfError naming the value and the known names otherwise."""
    if name is None:
        return DEFAULT
    if name in PROTOCOLS:
        return name
    if name in ALIASES:
        return ALIASES[name]
    raise ConfError(f"protocol {name!r}: expected one of {list(PROTOCOLS)} (or the old names "
                    f"{', '.join(f'{k} = {v}' for k, v in ALIASES.items())})")


def canonical_record(record):
    """A run record (a parsed ``conf.json``) with its ``inputs.protocol`` in the current
    vocabulary, so that a run recorded under an old name compares equal to the same run now;
    anything else is returned unchanged."""
    inputs = record.get("inputs") if isinstance(record, dict) else None
    if isinstance(inputs, dict) and inputs.get("protocol") in ALIASES:
        return dict(record, inputs=dict(inputs, protocol=ALIASES[inputs["protocol"]]))
    return record
