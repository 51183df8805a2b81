"""Where a Rerun recording goes and how the viewer lays it out: the .rrd file and the
gRPC server (:func:`make_sinks`), the blueprint sent at start (:func:`blueprint`)."""

from __future__ import annotations

import ipaddress
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb

#: the entity paths the blueprint shows (rerun_sink.py logs under them)
IMAGE = "camera/image"
CODES = "stages/codes"
WORLD = "world"
LOG = "log"

DEFAULT_GRPC_PORT = 9876  # what `rerun` connects to without arguments


def viewer_url(bind: str, port: int | None) -> str:
    """The address ``RerunSink(serve=True, bind=, port=)`` serves (its ``url``; the same
    string the SDK's server sink reports), for a caller that does not hold the sink."""
    return f"rerun+http://{bind}:{DEFAULT_GRPC_PORT if port is None else port}/proxy"


def make_sinks(
    rrd: Path | None, *, serve: bool, bind: str, port: int | None
) -> list[rr.FileSink | rr.GrpcServerSink]:
    """The sinks, all at once (``set_sinks`` replaces whatever was there).

    ``bind`` must be an IP literal and is the only address bound (Rerun's own default
    is 0.0.0.0, i.e. every interface)."""
    sinks: list[rr.FileSink | rr.GrpcServerSink] = []
    if rrd is not None:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(rrd), write_footer=True))
    if serve:
        try:
            ip = str(ipaddress.ip_address(bind))
        except ValueError as err:
            raise ValueError(f"bind must be an IP address such as 127.0.0.1, got {bind!r}") from err
        sinks.append(
            rr.GrpcServerSink(bind_ip=ip, port=DEFAULT_GRPC_PORT if port is None else port)
        )
    if not sinks:
        raise ValueError("RerunSink needs an .rrd path, serve=True, or both")
    return sinks


def blueprint() -> rrb.Blueprint:
    """Top: camera with overlays | 3D | codes over the text log. Bottom: time series."""
    top = rrb.Horizontal(
        rrb.Spatial2DView(name="Camera: detections by fate", origin=IMAGE),
        rrb.Spatial3DView(name="3D (gravity up)", origin=WORLD),
        rrb.Vertical(
            rrb.Spatial2DView(name="Code images", origin=CODES),
            rrb.TextLogView(name="Log", origin=LOG),
        ),
        column_shares=[2, 2, 1],
    )
    plots = rrb.Grid(
        rrb.TimeSeriesView(name="Camera tilt (deg)", origin="gravity", contents="$origin/tilt_deg"),
        rrb.TimeSeriesView(
            name="Gravity quality (deg, valid 0/1)",
            origin="gravity",
            contents=["$origin/sigma_deg", "$origin/error_deg", "$origin/valid"],
        ),
        rrb.TimeSeriesView(name="Timing (ms)", origin="timing"),
        rrb.TimeSeriesView(name="IMU acc (m/s²)", origin="imu/acc"),
        rrb.TimeSeriesView(name="IMU gyro (rad/s)", origin="imu/gyro"),
        rrb.TimeSeriesView(name="Counts", origin="counts"),
        grid_columns=3,
    )
    return rrb.Blueprint(
        rrb.Vertical(top, plots, row_shares=[3, 2]),
        rrb.TimePanel(timeline="sensor_time"),
        collapse_panels=False,
    )
