"""HMI: the thesis's LabVIEW panels (seed notes "HMI panels") as one live web page.

``core`` keeps the latest samples, the decimated history and the
calibration (pure); ``web`` serves the page, Plotly and the WebSocket on its
own thread; ``__main__`` is the service shell between them and the bus.
"""

from services import require

require("hmi")
