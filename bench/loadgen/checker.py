"""The bookkeeping of every answer: exactly once, in order, the samples that were sent."""

from __future__ import annotations

import numpy as np

from bench.loadgen.traffic import (
    SAMPLE_TIMES,
    Column,
    FrameCodec,
    LoadSpec,
    StreamResult,
    column_array,
)


class AnswerChecker(FrameCodec):
    """A stream's frames and the check of its answers."""

    def __init__(self, spec: LoadSpec, sid: int, pool: np.ndarray) -> None:
        super().__init__(spec, sid, pool)
        self.r = StreamResult(sid)
        self.next_answer_seq = 0
        self.keep_whole = spec.denoise != "off" and sid < spec.verify_streams and not spec.echo
        # mode off: every keep_every-th answer is kept for the /compensate check (0: none),
        # from a phase of its own, so that the streams keep theirs at different times (not
        # all at seq 0, a burst of the generator's work that would show in round trips)
        self.keep_every = spec.verify_every if spec.denoise == "off" and not spec.echo else 0
        frames = self.keep_every
        if spec.rate_hz:  # a paced stream sends about this many frames in the run
            frames = min(frames, max(1, int(spec.duration_s * spec.rate_hz / spec.frame)))
        self.keep_phase = sid % max(1, frames)
        self.whole_counts: list[int] = []
        self.whole_out: list[np.ndarray] = []
        self.times = SAMPLE_TIMES

    def check_answer(self, seq: int, t: Column, x: Column, *, final: bool) -> None:
        """Exactly once, in order; the answered times are the next samples sent, bit for bit
        (compared as bytes or floats with the shared table of sample times)."""
        r = self.r
        if not final:
            if seq != self.next_answer_seq:
                raise RuntimeError(f"answer seq {seq}, expected {self.next_answer_seq}")
            self.next_answer_seq += 1
            r.frames_answered += 1
        start = r.samples_answered
        if isinstance(t, list):
            n = len(t)
            same = t == self.times.floats(start, start + n)
        else:
            n = len(t) >> 3
            same = t == self.times.raw(start, start + n)
        if n:
            if not same:
                raise RuntimeError(
                    f"frame {seq}: answered times are not samples {start}..{start + n - 1} "
                    "(lost, duplicated or reordered samples)"
                )
            r.samples_answered += n
        if self.keep_whole:
            self.whole_out.append(column_array(x))
        elif self.keep_every and not final and seq % self.keep_every == self.keep_phase:
            _, sent_x = self.frame_samples(seq)
            r.kept.append((seq, sent_x.tolist(), column_array(x).tolist()))
