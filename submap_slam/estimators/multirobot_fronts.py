"""The per-robot front ends of the multi-robot estimator: in the estimator's process, or each in a process of its own.

:class:`~submap_slam.estimators.multirobot.MultiRobotEstimator` reads a robot's front end (a
:class:`~submap_slam.estimators.submap.SubmapEstimator` in the robot's own frame) only through
the :class:`FrontEnd` interface below. Nothing flows back into a front end, so each one can run
on its own: :class:`LiveFrontEnd` runs it in the caller's process (the sequential run);
:class:`FrontEndProcesses` runs each robot's front end in a spawned process over the
robot's whole step stream, and gives the estimator a :class:`ReplayedFrontEnd` per robot that
shows, at every step the estimator replays, exactly the state the live front end had then.

That works because everything the estimator reads of a front end changes only when a submap
closes (or at the final solve) — the closed submaps, their landmarks' front-end global ids and merges
(``SubmapEstimator.matching``), and the bases of the front end's own graph
(``SubmapEstimator.fusion``) — except the current pose, which changes at every step. A worker
therefore sends, in chunks, each step's labels and current pose, and after every step that
closed submaps a :class:`FrontSnapshot` of the rest. The replayed run equals the sequential
run to the last bit (``tests/test_multirobot.py`` checks it) as long as the front end itself is
deterministic, which the single-robot contract tests (``tests/test_estimator_contract.py``).
"""

from __future__ import annotations

import multiprocessing
import queue as queue_module
import traceback
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from ..stream import Step
from .base import EstimatorSetup
from .submap import SubmapConfig, SubmapEstimator
from .submap.record import Submap

__all__ = ["FrontEnd", "LiveFrontEnd", "FrontSnapshot", "ReplayedFrontEnd", "FrontEndProcesses", "own_frame_setups"]


def own_frame_setups(setups: list[EstimatorSetup]) -> list[EstimatorSetup]:
    """Each robot's front-end setup: the first robot at its start, the others at the origin of
    their own frame with zero covariance (their starts are unknown)."""
    return [s if r == 0 else EstimatorSetup(s.motion, s.sensor, np.zeros(3), np.zeros((3, 3)))
            for r, s in enumerate(setups)]


@dataclass(frozen=True)
class FrontSnapshot:
    """What the multi-robot estimator reads of a front end, after a step that closed submaps.

    Attributes:
        steps: steps processed when it was taken (all of them after :meth:`FrontEnd.finalize`).
        submaps: the submaps closed since the previous snapshot.
        bases: ``(n + 1, 3)`` every base of the front end's graph, own frame (``n`` closed submaps).
        global_of: run label → front-end global id, for the new submaps' labels and aliases
            (the front end never changes an id once given).
        merged: front-end global id → its canonical id, for every merged id (the whole table).
    """

    steps: int
    submaps: list[Submap]
    bases: np.ndarray
    global_of: dict[int, int]
    merged: dict[int, int]


class FrontEnd:
    """What the multi-robot estimator reads of one robot's front end, all in the robot's own
    frame: the state of the last :class:`FrontSnapshot` and the current pose after the last step.
    Subclasses feed it (:class:`LiveFrontEnd`, :class:`ReplayedFrontEnd`)."""

    def __init__(self, known: bool):
        self.known = known
        self.submaps: list[Submap] = []
        """The closed submaps, in order."""
        self.steps = 0
        """Steps processed."""
        self._bases = np.zeros((1, 3))
        self._global_of: dict[int, int] = {}
        self._merged: dict[int, int] = {}
        self._pose: tuple[np.ndarray, np.ndarray] = (np.zeros(3), np.zeros((3, 3)))

    def _apply(self, snapshot: FrontSnapshot) -> None:
        self.submaps.extend(snapshot.submaps)
        self._bases = snapshot.bases
        self._global_of.update(snapshot.global_of)
        self._merged = snapshot.merged

    def process(self, step: Step) -> np.ndarray:
        """The robot's next step; the labels ``(k,)`` of its detections."""
        raise NotImplementedError

    def finalize(self) -> None:
        """After the last step: close the open submap and solve the front end's graph."""
        raise NotImplementedError

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """``(K + 1, 3)`` poses and ``(K + 1, 3, 3)`` covariances (after :meth:`finalize`)."""
        raise NotImplementedError

    def front_id(self, label: int) -> int:
        """The front-end global id of a closed submap's landmark label."""
        return self._global_of[int(label)]

    def canonical(self, g: int) -> int:
        """The front-end global id ``g`` was merged into (``g`` itself if none)."""
        return self._merged.get(int(g), int(g))

    def base(self, i: int) -> np.ndarray:
        """``(3,)`` base ``i`` of the front end's graph (``0 ≤ i ≤`` number of closed submaps)."""
        return self._bases[i].copy()

    def current_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """``(3,)`` pose and ``(3, 3)`` covariance after the last step."""
        return self._pose[0].copy(), self._pose[1].copy()

    def final_labels(self, labels: np.ndarray) -> np.ndarray:
        """Run labels ``(k,)`` → canonical front-end global ids (-1: not in a closed submap)."""
        if self.known:
            return labels
        return np.array([self.canonical(self._global_of[lb]) if lb in self._global_of else -1
                         for lb in labels.tolist()], dtype=np.int64)


class LiveFrontEnd(FrontEnd):
    """A :class:`FrontEnd` over a :class:`SubmapEstimator` in this process.

    After every step it reads the estimator the same way — the snapshot if submaps closed, then
    the current pose — and answers every question from what it read, never reading the
    estimator at other times. So the front end's whole sequence of calls is the same whoever
    reads the answers, this process or a worker's parent, and the two runs are equal without
    relying on reads of an iSAM2 estimate being free of effects (iSAM2 updates its solution
    lazily, when it is read).

    Attributes:
        estimator: the front end.
        snapshot: the snapshot the last step (or :meth:`finalize`) took, ``None`` if it closed nothing.
    """

    def __init__(self, setup: EstimatorSetup, config: SubmapConfig):
        super().__init__(config.local.association.mode == "known")
        self.estimator = SubmapEstimator(setup, config)
        self.snapshot: FrontSnapshot | None = None
        self._pose = self.estimator.current_pose()

    def process(self, step: Step) -> np.ndarray:
        labels = self.estimator.process(step)
        self.steps += 1
        self._read()
        self._pose = self.estimator.current_pose()
        return labels

    def _read(self, always: bool = False) -> None:
        est, matching = self.estimator, self.estimator.matching
        new = est.submaps[len(self.submaps):]
        if not new and not always:
            self.snapshot = None
            return
        labels = [int(lb) for s in new for lb in (*s.labels.tolist(), *s.aliases)]
        self.snapshot = FrontSnapshot(
            steps=self.steps, submaps=list(new),
            bases=np.array([est.fusion.base(i) for i in range(len(est.submaps) + 1)]).reshape(-1, 3),
            global_of={lb: int(matching.global_of[lb]) for lb in labels},
            merged=matching.merged())
        self._apply(self.snapshot)

    def finalize(self) -> None:
        self.estimator.finalize()
        self._read(always=True)  # its final solve moved the bases

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        return self.estimator.trajectory()


@dataclass(frozen=True)
class _Chunk:
    """Steps ``first … first + len(labels) − 1`` (0-based) of a worker: their time, labels and
    the current pose after each; ``snapshot`` (or ``None``) is the state after the last of them."""

    first: int
    times: np.ndarray
    labels: list[np.ndarray]
    poses: np.ndarray
    covs: np.ndarray
    snapshot: FrontSnapshot | None


@dataclass(frozen=True)
class _Final:
    """After :meth:`LiveFrontEnd.finalize`: its snapshot and the front end's trajectory."""

    snapshot: FrontSnapshot
    poses: np.ndarray
    covs: np.ndarray


@dataclass(frozen=True)
class _Failed:
    text: str


def _front_end_worker(robot: int, setup: EstimatorSetup, config: SubmapConfig, steps: list[Step], hide_ids: bool,
                      out, chunk: int, blas_threads: int | None) -> None:
    """Process target: run one robot's front end over ``steps`` and put its messages on ``out``:
    the start pose, :class:`_Chunk` s of at most ``chunk`` steps (one ends at every step that
    closed submaps), a :class:`_Final`; a :class:`_Failed` with the traceback on an error."""
    try:
        with threadpool_limits(limits=blas_threads, user_api="blas"):
            front = LiveFrontEnd(setup, config)
            out.put(front.current_pose())
            first, times, labels, poses, covs = 0, [], [], [], []
            for k, step in enumerate(steps):
                labels.append(front.process(step.without_ids() if hide_ids else step))
                pose, cov = front.current_pose()
                times.append(step.time)
                poses.append(pose)
                covs.append(cov)
                if front.snapshot is not None or len(labels) >= chunk or k == len(steps) - 1:
                    out.put(_Chunk(first, np.array(times), labels, np.array(poses).reshape(-1, 3),
                                   np.array(covs).reshape(-1, 3, 3), front.snapshot))
                    first, times, labels, poses, covs = k + 1, [], [], [], []
            front.finalize()
            out.put(_Final(front.snapshot, *front.trajectory()))
    except BaseException:  # noqa: BLE001 — the parent raises it, naming the robot
        out.put(_Failed(f"robot {robot}'s front end failed:\n{traceback.format_exc()}"))


class ReplayedFrontEnd(FrontEnd):
    """A :class:`FrontEnd` whose :class:`LiveFrontEnd` runs in a worker process
    (:func:`_front_end_worker`): each :meth:`process` replays the worker's next step — its
    labels, its current pose and the snapshot taken after it, if any — waiting for the worker
    to have sent it.

    Args:
        robot: the robot's index (for messages).
        receive: ``() -> message``: the worker's next message (blocking).
        known: the front end is in known-association mode (its labels are the global ids).
    """

    def __init__(self, robot: int, receive, known: bool):
        super().__init__(known)
        self.robot = robot
        self._receive = receive
        self._labels: list[np.ndarray | None] = []
        self._times: list[float] = []
        self._poses = [self._next(tuple)]  # the current pose after each step, from step 0
        self._snapshots: dict[int, FrontSnapshot] = {}  # by the steps they follow
        self._final: _Final | None = None
        self._pose = self._poses[0]

    def _next(self, kind):
        message = self._receive()
        if isinstance(message, _Failed):
            raise RuntimeError(message.text)
        if not isinstance(message, kind):
            raise RuntimeError(f"robot {self.robot}'s front end: unexpected message {type(message).__name__}")
        return message

    def process(self, step: Step) -> np.ndarray:
        k = self.steps
        while len(self._labels) <= k:
            if self._final is not None:
                raise RuntimeError(f"robot {self.robot}'s front end: step {k} is not in its stream "
                                   f"({len(self._labels)} steps)")
            message = self._next((_Chunk, _Final))
            if isinstance(message, _Final):
                self._final = message
                continue
            if message.first != len(self._labels):
                raise RuntimeError(f"robot {self.robot}'s front end: steps from {message.first} received after "
                                   f"{len(self._labels)} steps")
            self._labels.extend(message.labels)
            self._times.extend(message.times.tolist())
            self._poses.extend(zip(message.poses, message.covs))
            if message.snapshot is not None:
                self._snapshots[message.snapshot.steps] = message.snapshot
        if self._times[k] != step.time:
            raise RuntimeError(f"robot {self.robot}'s front end: step {k} is at {self._times[k]} s in its stream, "
                               f"at {step.time} s in the replay")
        self.steps = k + 1
        if self.steps in self._snapshots:
            self._apply(self._snapshots.pop(self.steps))
        self._pose = self._poses[self.steps]
        self._poses[k] = None  # replayed: free it
        labels, self._labels[k] = self._labels[k], None
        return labels

    def finalize(self) -> None:
        if self._final is None:
            self._final = self._next(_Final)
        self._apply(self._final.snapshot)

    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        if self._final is None:
            raise RuntimeError(f"robot {self.robot}'s front end: trajectory() before finalize()")
        return self._final.poses, self._final.covs


class FrontEndProcesses:
    """One spawned process per robot running its front end; :attr:`fronts` replay them.

    Use as a context manager: on exit the workers are joined (terminated if the run failed).

    Args:
        setups: each robot's front-end setup (:func:`own_frame_setups`).
        config: the front ends' configuration.
        streams: each robot's steps.
        hide_ids: give the front ends the steps without landmark ids (unknown association).
        chunk: most steps per message.
        blas_threads: BLAS threads per worker.
        timeout: s to wait for a worker's next message before giving up.
    """

    def __init__(self, setups: list[EstimatorSetup], config: SubmapConfig, streams: list[list[Step]], hide_ids: bool,
                 chunk: int = 200, blas_threads: int | None = 1, timeout: float = 3600.0):
        context = multiprocessing.get_context("spawn")  # not fork: this process may hold gtsam and BLAS threads
        self._queues = [context.Queue() for _ in setups]
        self._processes = [context.Process(target=_front_end_worker, name=f"front-end-{r}", daemon=True,
                                           args=(r, setup, config, steps, hide_ids, q, chunk, blas_threads))
                           for r, (setup, steps, q) in enumerate(zip(setups, streams, self._queues))]
        for process in self._processes:
            process.start()
        self.timeout = timeout
        known = config.local.association.mode == "known"
        try:  # each waits for its worker's start pose
            self.fronts = [ReplayedFrontEnd(r, self._receiver(r), known) for r in range(len(setups))]
        except BaseException as e:
            self.__exit__(type(e), e, None)
            raise

    def _receiver(self, r: int):
        def receive():
            waited = 0.0
            while True:
                try:
                    return self._queues[r].get(timeout=1.0)
                except queue_module.Empty:
                    waited += 1.0
                    process = self._processes[r]
                    if not process.is_alive():
                        raise RuntimeError(f"robot {r}'s front-end process ended (exit code {process.exitcode}) "
                                           "before sending its results") from None
                    if waited >= self.timeout:
                        raise RuntimeError(f"robot {r}'s front end sent nothing for {self.timeout:.0f} s") from None
        return receive

    def __enter__(self) -> "FrontEndProcesses":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        for process in self._processes:
            if exc_type is not None:
                process.terminate()
            process.join()
        for q in self._queues:
            q.close()

