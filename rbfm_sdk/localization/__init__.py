"""Global localisation (paper appendix "Global Localization", §3.2 dynamic target reaching).

Modules, lowest first (import what you need; nothing here is imported by ``import rbfm_sdk``,
and only :mod:`.filter` loads filterpy):

* :mod:`.protocol` — the ``rbfm-pose/1`` line protocol: :class:`~.protocol.PoseSample`,
  strict :func:`~.protocol.parse_line` (raises :class:`~.protocol.ProtocolError` naming the
  field), :func:`~.protocol.encode_sample`, the token handshake;
* :mod:`.client` — :class:`~.client.TcpPoseClient`, a non-blocking background reader;
* :mod:`.emulator` / :mod:`.servers` — emulated trackers (noise, latency, jitter, dropouts,
  outliers), the emulator TCP server and a replay server;
* :mod:`.filter` — :class:`~.filter.PoseFilter`: one filterpy Kalman filter per tracker;
* :mod:`.world` — the world frame anchored at the robot's initial footprint;
* :mod:`.config` — ``firmware_configs/g1_29dof_localization.yaml``;
* :mod:`.targets` — scripted moving targets from spec strings, the reaching metric;
* :mod:`.service` — :class:`~.service.Localization`, the facade the runtime polls.
"""
