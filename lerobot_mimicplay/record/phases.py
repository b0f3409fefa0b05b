"""Where `lerobot-record` is in its protocol, for a simulated robot that must reset its world.

A real robot's scene is reset by a person during lerobot-record's reset phase; a sim robot has to
reset its env when a new episode starts, but lerobot-record tells robots nothing about episodes.
It does announce them, through `log_say` -> `logging.info("Recording episode N")`. This handler
listens for that line; the robot resets at its next observation, with N (the dataset's episode
count, so re-recorded and resumed episodes get the same seed). Tied to lerobot-record's wording:
if it changes, episodes fall back to one env episode per connection (and a warning says so).
"""

from __future__ import annotations

import logging
import re

_EPISODE = re.compile(r"^Recording episode (\d+)$")


class RecordPhaseWatcher(logging.Handler):
    def __init__(self) -> None:
        super().__init__(level=logging.INFO)
        self.pending_episode: int | None = None
        self.seen_any = False

    def emit(self, record: logging.LogRecord) -> None:
        try:
            match = _EPISODE.match(str(record.getMessage()).strip())
        except Exception:  # never let logging break the recording
            return
        if match:
            self.pending_episode = int(match.group(1))
            self.seen_any = True

    def take(self) -> int | None:
        """The episode that starts now, once; None when no new episode was announced."""
        episode, self.pending_episode = self.pending_episode, None
        return episode

    def install(self) -> None:
        logging.getLogger().addHandler(self)

    def remove(self) -> None:
        logging.getLogger().removeHandler(self)
