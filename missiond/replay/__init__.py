"""Replay: a finished mission's samples relearned, in its own batches, with its settings or others.

    missiond replay runs/missiond --out runs/replay                         # the mission's own posterior
    missiond replay runs/missiond --mapper exact --out runs/replay-exact     # what the exact GP gives
    missiond replay runs/missiond --grid gp.kernel=rbf,matern52 --jobs 2 --out runs/grid

`log` reads the state directory, `relearn` is the pure core (the GP worker's regressor, batch by batch),
`outputs` writes the mission's own files for the new model, `grid` runs combinations of settings here or
on Dask (`missiond.bench.cluster`), `command` is the subcommand. Above `bench` in the layers: it shares
the bench's cluster runner and progress bar.
"""
