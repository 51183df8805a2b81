"""IMU samples waiting for their frame; separate accel and gyro topics merged into one."""

from __future__ import annotations

import numpy as np

from jenga_stream.streaming.frames import F64, ImuSamples

GYRO_MAX_AGE_NS = 50_000_000


class ImuCollector:
    """IMU samples waiting for their frame. United samples go in as they are; split topics
    are merged at the accel's times with the latest gyro no older than ``gyro_max_age_ns``
    (NaN otherwise); gyro alone (no accel topic) goes in at the gyro's times, acc NaN."""

    def __init__(self, *, split: bool, gyro_max_age_ns: int) -> None:
        self.split, self.gyro_max_age_ns = split, gyro_max_age_ns
        self._gyro: tuple[int, F64] | None = None
        self.clear()

    def clear(self) -> None:
        self._t: list[int] = []
        self._acc: list[F64] = []
        self._gyr: list[F64] = []

    def add(self, role: str, stamp: int, acc: F64, gyro: F64) -> None:
        if role == "gyro":
            if self.split:
                self._gyro = (stamp, gyro)
                return
            acc = np.full(3, np.nan)  # a gyro topic's acc fields are not a measurement
        if role == "accel":
            last = self._gyro
            fresh = last is not None and 0 <= stamp - last[0] <= self.gyro_max_age_ns
            gyro = last[1] if fresh and last is not None else np.full(3, np.nan)
        self._t.append(stamp)
        self._acc.append(acc)
        self._gyr.append(gyro)

    def take(self) -> ImuSamples:
        if not self._t:
            return ImuSamples.empty()
        out = ImuSamples(np.array(self._t, np.int64), np.array(self._acc), np.array(self._gyr))
        self.clear()
        return out
