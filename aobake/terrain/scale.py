"""Terrain blocks as Dask tasks: a scene too large for one machine polygonises and density-AOs
its blocks on a cluster's workers.  [edge: dask.distributed, the optional extra]

Each block is `bake.bake_block`, a plain function of picklable arguments; the density is sent to
every worker once (scattered), each task returns one block's surface and AO, and the client
welds them. A vertex's key seeds its rays and its samples come from the same lattice values
in whichever block computes it, so the result equals the single-machine bake's.
"""

from __future__ import annotations

import uuid


def run_blocks(client, bake_block, density, lattice, indices, block: int, apron: int, ao, pattern) -> list:
    """`bake_block` (terrain.bake's, passed in: it is the caller's) for every block index on
    `client`'s workers; results in the order of `indices`."""
    token = uuid.uuid4().hex[:8]
    [remote] = client.scatter([density], broadcast=True, hash=False)
    futures = [client.submit(bake_block, remote, lattice, tuple(index), block, apron, ao, pattern,
                             pure=False, key=f"aobake-terrain-block-{'-'.join(map(str, index))}-{token}")
               for index in indices]
    try:
        return client.gather(futures)
    finally:
        client.cancel(futures)
