"""Methods layer: method 'bnb', exact best-first branch and bound over mode prefixes (``docs/bnb.md``).

A node of the tree is a mode prefix; its lower bound is the lifted QP of the cost (13) with the
prefix's stages exact ((4)-(6)) and the later stages relaxed (:mod:`hybridmpc.relaxation`), its
children's keys are dual bounds from its optimum, and a relaxed optimum that is a true
trajectory closes it; a leaf is the QP (16)-(17) of its sequence. Modules, one job each:

* :mod:`.method` -- :func:`solve_bnb`, :func:`prepare`: options, incumbents, the per-problem
  cache, re-simulation checks;
* :mod:`.improve` -- improving a feasible answer: the modes the true system follows after a
  stopped search, windows of stages searched exactly around an incumbent (option ``improve``);
* :mod:`.tables` -- the lifted tables of a problem, packed for the compiled search
  (:mod:`.packing`: named constants as three arrays; :mod:`.readers`: their compiled readers);
* :mod:`.tree`, :mod:`.nodes` -- the tree logic (node rows, child bounds, realizability) and the
  node QPs, in numba;
* :mod:`.kernel` -- the compiled best-first search and its compilation (on two cores);
  :mod:`.callees` -- the callees it calls through their compiled addresses;
* :mod:`.progress` -- a long search's progress (nodes, incumbent, bound, gap) while it runs, and
  the stop a progress function may ask for;
* :mod:`.rules` -- the rules the search, the control step and the front door share;
* :mod:`.leaves` -- the QP of one mode prefix by DAQP: the answer's leaf re-solved as the caller
  asks (``leaves='condensed'``, a regularised Hessian), and the tests' oracle of the node QPs;
* :mod:`.compiled_step` -- the compiled control step (state in, checked answer out: the search
  between two compiled halves); the node QPs' Goldfarb–Idnani solver is
  :mod:`hybridmpc.backends.activeset`;
* :mod:`.solver` -- :class:`BnBSolver`, the persistent solver of one problem (the compiled step,
  the full path where it does not apply).

Importing this package loads no numba: :mod:`.kernel`, :mod:`.leaves` and :mod:`.compiled_step`
are imported by the first solve that needs them.
"""

from ...relaxation import StageRelaxation, stage_relaxation
from .method import PRUNE_TOL, prepare, solve_bnb
from .progress import Progress
from .solver import BnBSolver

__all__ = ["solve_bnb", "prepare", "BnBSolver", "Progress", "StageRelaxation", "stage_relaxation", "PRUNE_TOL"]
