"""Progress of a long phase: a tqdm bar with its ETA on a terminal, otherwise one plain line per
quarter and one at the end (CI logs stay short)."""
import shutil
import sys
import time

from tqdm import tqdm


class Progress:
    """`with Progress("sumo", total, unit="s") as p: p.update_to(done)`, or `close()` at the end."""

    def __init__(self, label, total, unit="it"):
        self.label, self.total, self.unit = label, total, unit
        self.terminal = sys.stderr.isatty()
        # get_terminal_size falls back to 80 columns where the terminal reports none.
        self.bar = (tqdm(total=total, desc=label, unit=unit, ncols=shutil.get_terminal_size().columns)
                    if self.terminal else None)
        self.done, self.quarter, self.start = 0.0, 0, time.time()

    def __enter__(self):
        return self

    def __exit__(self, kind, *_):
        if kind is None:
            self.close()
        elif self.bar is not None:
            self.bar.close()

    def close(self):
        """Ends the phase: the bar's last state, or a last plain line."""
        if self.bar is not None:
            self.bar.close()
        else:
            print(f"{self.label}: done, {self.total:g} {self.unit} in {time.time() - self.start:.1f} s",
                  file=sys.stderr, flush=True)

    def update_to(self, done):
        done = min(done, self.total)
        if self.bar is not None:
            self.bar.update(done - self.done)
        elif self.total > 0:
            q = min(int(4 * done / self.total), 3)
            if q > self.quarter:
                self.quarter = q
                elapsed = time.time() - self.start
                eta = elapsed * (self.total - done) / max(done, 1e-9)
                print(f"{self.label}: {100 * done / self.total:.0f} % ({done:g}/{self.total:g} {self.unit}), "
                      f"{elapsed:.1f} s elapsed, ETA {eta:.0f} s", file=sys.stderr, flush=True)
        self.done = done
