"""Backends layer: QP solvers of the library's own, beside the wrappers of :mod:`hybridmpc.qp`.

* :mod:`.activeset` -- a dense dual active-set solver (Goldfarb-Idnani) in numba, callable from
  compiled code: one factorisation of a shared Hessian, cold, warm (a guessed active set) and
  resumed solves (a QP with the rows of the last one and more). It solves every node QP of
  method 'bnb' (:mod:`hybridmpc.methods.bnb.nodes`).
* :mod:`.gisteps` -- the steps of that method on its factors.

Importing this package loads no numba; importing :mod:`.activeset` does.
"""
