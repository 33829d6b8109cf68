"""The key expressions of one vehicle, in one place: `<prefix>/<vehicle>/...` (prefix and vehicle from the
[telemetry] configuration). Tools and the ACL example (config/zenoh-acl.json5) use the same names."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Keys:
    prefix: str = "mobman"
    vehicle: str = "v0"

    def _k(self, tail: str) -> str:
        return f"{self.prefix}/{self.vehicle}/{tail}"

    # publications (controller): JSON at the decimated rate, the binary cycle record at the loop rate
    @property
    def state(self) -> str:
        return self._k("controller/state")

    @property
    def estimate(self) -> str:
        return self._k("controller/estimate")

    @property
    def health(self) -> str:
        return self._k("controller/health")

    @property
    def raw(self) -> str:
        return self._k("controller/raw")

    # presence and queryables (controller)
    @property
    def alive(self) -> str:
        return self._k("controller/alive")

    @property
    def status(self) -> str:
        return self._k("controller/status")

    @property
    def config(self) -> str:
        return self._k("controller/config")

    @property
    def goal(self) -> str:
        return self._k("controller/goal")

    # bench only: the plant's ground truth
    @property
    def truth(self) -> str:
        return self._k("plant/truth")

    @property
    def json_topics(self) -> tuple[str, str, str]:
        return self.state, self.estimate, self.health
