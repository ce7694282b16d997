"""The page (:class:`ViewPage`, :mod:`rbfm_sdk.view.page`), fed live from a running loop
(:class:`LiveView`, :mod:`rbfm_sdk.view.live`: a listener of the run's recorder, drawing in
its own thread, never on the tick) or from a recording (:class:`Playback`,
:mod:`rbfm_sdk.view.playback`). The names every user of the view needs, in one place."""

from __future__ import annotations

from rbfm_sdk.view.live import LiveView, ViewStats
from rbfm_sdk.view.page import (
    DEFAULT_PORT,
    GHOST_AHEAD,
    INSTALL_HINT,
    PLOT_HZ,
    SCENE_HZ,
    WINDOW_S,
    ViewPage,
    check_port,
    require_viser,
)
from rbfm_sdk.view.playback import Playback

__all__ = ["DEFAULT_PORT", "GHOST_AHEAD", "INSTALL_HINT", "PLOT_HZ", "SCENE_HZ", "WINDOW_S",
           "LiveView", "Playback", "ViewPage", "ViewStats", "check_port", "require_viser"]
