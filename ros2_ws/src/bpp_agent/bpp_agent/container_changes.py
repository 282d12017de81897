"""When the agent has a full container changed for an empty one, as plain logic (no ROS).

A distribution centre closes a container when it is full and puts an empty one in its place.
"Full" is the user's rule (ChangeRule), any of:
- on_no_fit: a parcel fits in no open container: close the fullest and try the parcel again
  (the packing env's stream protocol, `on_unplaceable='close'`, so the graph and the env can be
  compared on the same stream);
- idle_arrivals K: a container took none of the last K parcels that arrived;
- fill_level f: a container's packed volume reached f of its own.
An empty container is never "full". ContainerLedger keeps what the rule needs per slot: the id
of the container in it (ids grow with age, as the cell and the packing env number them), the
volume and parcels it took, and the arrivals since it last took one.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ChangeRule:
    on_no_fit: bool = False
    idle_arrivals: int = 0      # 0: off
    fill_level: float = 0.0     # 0: off

    def __post_init__(self) -> None:
        if self.idle_arrivals < 0:
            raise ValueError(f'idle_arrivals must be >= 0 (0: off), got {self.idle_arrivals}')
        if not 0.0 <= self.fill_level <= 1.0:
            raise ValueError(f'fill_level must be in [0, 1] (0: off), got {self.fill_level}')

    @property
    def enabled(self) -> bool:
        return self.on_no_fit or self.idle_arrivals > 0 or self.fill_level > 0


class ContainerLedger:
    """Per container slot: id, packed volume (m^3), parcels, arrivals since it took one."""

    def __init__(self, n_containers: int, container_volume: float, rule: ChangeRule) -> None:
        if n_containers < 1 or not container_volume > 0:
            raise ValueError(f'bad ledger: {n_containers} containers of {container_volume} m^3')
        self.rule, self.container_volume = rule, float(container_volume)
        self.ids = list(range(n_containers))
        self.volume = [0.0] * n_containers
        self.boxes = [0] * n_containers
        self.idle = [0] * n_containers

    def arrival(self, chosen: int | None) -> None:
        """A parcel was decided: placed in slot `chosen`, or (None) in none."""
        for slot in range(len(self.ids)):
            self.idle[slot] = 0 if slot == chosen else self.idle[slot] + 1

    def placed(self, slot: int, volume: float) -> None:
        """A parcel came to rest in slot (its outcome)."""
        self.volume[slot] += float(volume)
        self.boxes[slot] += 1

    def fill(self, slot: int) -> float:
        return self.volume[slot] / self.container_volume

    def due(self) -> tuple[int, str] | None:
        """(slot, why) of a container the rule calls full before the next decision (the oldest
        first), or None."""
        rule = self.rule
        for slot in sorted(range(len(self.ids)), key=lambda s: self.ids[s]):
            if not self.boxes[slot]:
                continue
            if rule.fill_level > 0 and self.fill(slot) >= rule.fill_level:
                return slot, (f'container {self.ids[slot]} is {self.fill(slot):.1%} full '
                              f'(change at {rule.fill_level:.1%})')
            if rule.idle_arrivals > 0 and self.idle[slot] >= rule.idle_arrivals:
                return slot, (f'container {self.ids[slot]} took none of the last '
                              f'{self.idle[slot]} parcels')
        return None

    def fullest(self) -> int | None:
        """The used slot with the most packed volume (ties: the oldest), as the packing env
        closes on a parcel that fits nowhere; None when every container is empty."""
        used = [s for s in range(len(self.ids)) if self.boxes[s]]
        if not used:
            return None
        return max(used, key=lambda s: (self.volume[s], -self.ids[s]))

    def changed(self, slot: int, new_id: int) -> None:
        """An empty container (new_id) is in slot now."""
        self.ids[slot] = int(new_id)
        self.volume[slot], self.boxes[slot], self.idle[slot] = 0.0, 0, 0
