"""The sample delay each signal's training measured, offered as its ``delay``
(``vsd.hysteresis.delay_offer``): stored with the model (``quality.measured_delay``), said
in the log and shown by ``vsd ctl status``. The configuration is not changed: a delay moves
every pairing of pose and signal, so a person sets it (and trains again, which the changed
configuration asks for anyway)."""

from __future__ import annotations

from typing import Any

import numpy as np
import structlog

from vsd.config import CellConfig
from vsd.hysteresis import determine
from vsd.hysteresis.delay_offer import delay_offers
from vsd.identification.problem import IdentificationError
from vsd.trace import Trace

log = structlog.get_logger("vsd")


def measured_delays(trace: Trace, config: CellConfig) -> dict[str, dict[str, Any]]:
    """Per configured signal of the trace: what was measured and what is offered (empty
    when the analysis cannot run on this trace)."""
    try:
        result = determine([trace])
    except (IdentificationError, ValueError, np.linalg.LinAlgError) as exc:
        log.info("no sample delay measured", why=str(exc))
        return {}
    except Exception:  # a measurement offered on the side never fails the training
        log.exception("the sample delay analysis failed")
        return {}
    configured = {name: s.delay for name, s in config.signals.items()}
    offers = delay_offers(result, configured)
    return {o.signal: o.as_dict() for o in offers if o.signal in configured}


def delay_lines(delays: dict[str, dict[str, Any]]) -> list[str]:
    """One line per signal with an offer, for the log and the operator."""
    lines = []
    for name, d in delays.items():
        if d.get("offered") is not None:
            lines.append(
                f"signal {name}: its data are {d['measured_age'] * 1e3:+.1f} ms older than its "
                f"delay {d['configured']:g} s assumes; set signals.{name}.delay: {d['offered']:g}"
            )
    return lines
