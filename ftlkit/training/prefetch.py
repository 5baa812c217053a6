"""Batches made ahead: a thread samples the next training batch from the replay and copies it
to the device (pinned memory, its own CUDA stream) while the current update runs.

The thread draws exactly `count` batches, in order, from the generator it is given: the
batches and the generator's final state are those of drawing them one by one in the loop,
so that runs stay reproducible and resume identically.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable, Iterator

import torch

from ftlkit.model.dreamer import Batch

AHEAD = 2  # batches made ahead of the update that takes them


class Prefetcher:
    """Iterates over `count` batches of make_batch(), each made in a background thread."""

    def __init__(self, make_batch: Callable[[], Batch], count: int, device: torch.device):
        self.make_batch, self.count = make_batch, count
        self.stream = torch.cuda.Stream(device) if device.type == "cuda" else None
        self.ready: queue.Queue = queue.Queue(maxsize=AHEAD)
        self.thread = threading.Thread(target=self._produce, name="ftlkit-prefetch", daemon=True)

    def __iter__(self) -> Iterator[Batch]:
        self.thread.start()
        for _ in range(self.count):
            item = self.ready.get()
            if isinstance(item, BaseException):
                self.thread.join()
                raise item
            batch, copied = item
            if copied is not None:  # the update's stream waits for the copy, and owns its memory
                current = torch.cuda.current_stream()
                current.wait_event(copied)
                for tensor in vars(batch).values():
                    tensor.record_stream(current)
            yield batch
        self.thread.join()

    def _produce(self) -> None:
        try:
            for _ in range(self.count):
                if self.stream is None:
                    self.ready.put((self.make_batch(), None))
                    continue
                with torch.cuda.stream(self.stream):
                    batch = self.make_batch()
                    copied = torch.cuda.Event()
                    copied.record(self.stream)
                self.ready.put((batch, copied))
        except BaseException as err:  # re-raised in the consuming thread, with its traceback
            self.ready.put(err)
