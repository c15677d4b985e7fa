"""The rig's run as data: ``hil run`` builds the run once (its settings
through :mod:`hil.settings.builder`, its gain table read and checked once)
and writes it into the run folder as :data:`FILE`; each node it starts
reads that file (``hil plant|controller|capture --spec FILE``) instead of
options parsed again. The file holds the firmware configuration, the gains
in the firmware's format (a gain table as its JSON encoding, with its CRC),
the scenario, the bus, the fault plan (every fault's fields, the seed), the
back-end, trigger, FMI version and duration. A node run alone takes its
options instead (docs/how-to/real-board.md)."""

from __future__ import annotations

import dataclasses
import json
import pathlib

from hil.errors import HilError

FILE = "rig.json"
VERSION = 1


@dataclasses.dataclass(frozen=True)
class RigRun:
    scenario: str  # a scenario's name or a TOML file's absolute path
    config: object  # firmware_model.firmware.FirmwareConfig
    gains: object  # what the back-end takes: a GainTable in the config's format, or the float64 K array
    bus: object  # bus.transports.BusSpec
    plan: object  # hil.engine.faults.FaultPlan: the scenario's faults and the injected ones, with the seed
    backend: str = "c"
    trigger: str = "sync"
    fmi_version: int = 3
    duration_s: float = 10.0
    xcp_key: str | None = None  # the key file's absolute path (the secret stays in it): the slave locked


def write(path: pathlib.Path, run: RigRun) -> pathlib.Path:
    """``run`` into ``path`` (atomically)."""
    import numpy as np

    from firmware_model import gains as G
    from hil.outputs import write_json

    gains = ({"float64": np.asarray(run.gains, dtype=float).tolist()} if isinstance(run.gains, np.ndarray)
             else {"table": G.to_json(run.gains)})
    write_json(path, {"format": "flexarm-rig-run", "version": VERSION, "scenario": run.scenario,
                      "firmware": run.config.to_json(), "gains": gains, "bus": dataclasses.asdict(run.bus),
                      "faults": run.plan.to_spec(), "backend": run.backend, "trigger": run.trigger,
                      "fmi_version": run.fmi_version, "duration_s": run.duration_s, "xcp_key": run.xcp_key})
    return path


class RunFileError(HilError, ValueError):
    """A run file a node cannot use: names the file and the field."""

    exit_code = 2


def read(path: str | pathlib.Path) -> RigRun:
    """The run of a file :func:`write` wrote."""
    import numpy as np

    from bus.transports import BusSpec
    from firmware_model import gains as G
    from firmware_model.firmware import FirmwareConfig
    from hil.engine.faults import FaultPlan

    path = pathlib.Path(path)
    try:
        d = json.loads(path.read_text())
        if d.get("format") != "flexarm-rig-run" or d.get("version") != VERSION:
            raise RunFileError(f"{path}: not a rig run file of version {VERSION}")
        g = d["gains"]
        gains = (np.array(g["float64"], dtype=float) if "float64" in g else G.from_json(g["table"], f"{path}: gains"))
        return RigRun(d["scenario"], FirmwareConfig.from_json(d["firmware"]), gains, BusSpec(**d["bus"]),
                      FaultPlan.from_spec(d["faults"]), d["backend"], d["trigger"], int(d["fmi_version"]),
                      float(d["duration_s"]), d.get("xcp_key"))
    except RunFileError:
        raise
    except OSError as e:
        raise RunFileError(f"{path}: cannot read the run file ({e.strerror})") from None
    except (ValueError, KeyError, TypeError) as e:
        raise RunFileError(f"{path}: not a usable rig run file ({type(e).__name__}: {e})") from None
