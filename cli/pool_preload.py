"""Imported by the pool's fork server (cli/pool.py, ``preload``): the imports every `paper`
and `report --jobs` worker needs (``pool_jobs.warm_up``), done once in the server, so each
worker forked from it starts with them."""

from sphere_track.cli.pool_jobs import warm_up

warm_up()
