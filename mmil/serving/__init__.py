"""Run a trained policy on a robot: a policy server, its wire format and a torch-free client.

- :mod:`mmil.serving.wire`: msgpack messages, arrays as raw bytes with dtype and shape (no pickle);
- :mod:`mmil.serving.contract`: what a served policy takes and returns, and the observation check;
- :mod:`mmil.serving.server`: :class:`~mmil.serving.server.PolicyServer` (``python -m mmil.serve``);
- :mod:`mmil.serving.session`: one client's episode on the server (masks, history, noise);
- :mod:`mmil.serving.client`: :class:`~mmil.serving.client.PolicyClient` and
  :class:`~mmil.serving.client.ChunkRunner` (asynchronous chunks), numpy + pyzmq + msgpack only.

This package's ``__init__`` imports nothing, so that the client imports without torch.
See docs/SERVING.md.
"""
