"""The run in the browser: ``rbfm-sdk run … --view [PORT]`` (live) and ``rbfm-sdk view
RUN_DIR`` (a recording), one page served on 127.0.0.1 by `viser <https://viser.studio>`_
(``pip install "rbfm-sdk[view]"``).

* :mod:`rbfm_sdk.view.scene` — the G1 from the project's MJCF, posed by ``mj_kinematics``;
* :mod:`rbfm_sdk.view.page` — the page: robot, ghost, target, status and timing plots;
* :mod:`rbfm_sdk.view.live` — its live feed (a listener of the run's recorder, drawing in
  its own thread, never on the tick);
* :mod:`rbfm_sdk.view.playback` — the playback of a ``run.mcap``;
* :mod:`rbfm_sdk.view.app` — the names of the three above, in one place;
* :mod:`rbfm_sdk.view.screenshot` — the page in headless Chromium (tests, docs).

Nothing here is imported by the runtime: viser is an optional extra.
"""
