"""The exact crossing-5d grid game and its values (numpy; no torch).

* ``lattice``: the grid and multilinear interpolation weights;
* ``game``: the line game on the grid and its value-iteration solver (``LineGame``, ``solve``);
* ``crossing``: the crossing-5d variants (Deception Game, per-type, robust) as line games;
* ``value``: a solved value as a function of the joint state (``GridValue``);
* ``solve``: solving all variants and the on-disk cache (``load_or_solve``);
* ``io``: the cache's file format and its metadata checks;
* ``policies``: the Table 1 policies and adversaries built on the values.
"""

from .crossing import CrossingGridConfig
from .game import LineGame, SolverSettings, SolveStatus, solve
from .io import load_values, save_values
from .lattice import Grid
from .value import GridValue

__all__ = ["Grid", "CrossingGridConfig", "LineGame", "SolverSettings", "SolveStatus", "solve",
           "GridValue", "load_values", "save_values"]
