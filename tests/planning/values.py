"""Values the planning unit tests build on: frames of a data set 'ds' and points on the equator."""

from datetime import UTC, datetime, timedelta

from app.geo import KM_PER_DEG_LAT
from app.kg.namespace import graph_iri, iri
from app.kg.pathlets import FrameInfo

T0 = datetime(2024, 1, 1, tzinfo=UTC)
HOUR = timedelta(hours=1)


def lon_at(x_km: float) -> float:
    """The longitude of the equator point x_km east of (0, 0) (a degree there is KM_PER_DEG_LAT)."""
    return x_km / KM_PER_DEG_LAT


def infos(n: int, start: datetime = T0, step: timedelta = HOUR) -> list[FrameInfo]:
    """n back-to-back frames of a data set 'ds', step long, from start."""
    return [
        FrameInfo(
            index=i,
            iri=iri("frame", "ds", i),
            graph=graph_iri("frame", "ds", str(i)),
            start=start + i * step,
            end=start + (i + 1) * step,
            duration_s=step.total_seconds(),
        )
        for i in range(n)
    ]
