"""The ground station: a local web page with the annotated video, the state and an e-stop button.

See :mod:`flowavoid.groundstation.server`.  The page files (``index.html``, ``app.js``,
``style.css``) live in this package and load nothing from the network.
"""

from flowavoid.groundstation.server import DEFAULT_PORT, GroundStation

__all__ = ["GroundStation", "DEFAULT_PORT"]
