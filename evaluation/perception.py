"""The detector and the tracker in one process, wired as the services are on the bus: each revolution is
detected with the tracks of the revolutions before it fed back (``services.detector.priors``), then
tracked. Used by the evaluations and the in-process experiments."""

from __future__ import annotations

from services.detector.core import Detector
from services.detector.priors import revolution_priors
from services.tracker.core import Tracker
from shared.schemas import DetectionList, PointCloud, TrackList


class Perception:
    def __init__(self, detector: Detector | None = None, tracker: Tracker | None = None) -> None:
        self.detector = detector if detector is not None else Detector()
        self.tracker = tracker if tracker is not None else Tracker()
        self.tracks: TrackList | None = None

    def __call__(self, cloud: PointCloud) -> tuple[DetectionList, TrackList]:
        detections = self.detector.detect(cloud, revolution_priors(self.tracks, cloud))
        self.tracks = self.tracker.update(detections)
        return detections, self.tracks
