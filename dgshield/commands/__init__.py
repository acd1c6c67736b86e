"""Subcommands of ``dgshield``; add a module here to add a subcommand."""

from . import (
    bench,
    build,
    calibrate,
    calibrate_shield,
    compare,
    demo,
    exploit,
    record,
    replay,
    scenarios,
    shield_table,
    solve_grid,
    sweep,
    table1,
    table2,
    table3,
    train,
    train_predictor,
)

COMMANDS = (scenarios, compare, demo, bench, solve_grid, table1, table2, table3, train,
            shield_table, calibrate_shield, exploit, sweep, build, record, calibrate, replay,
            train_predictor)
