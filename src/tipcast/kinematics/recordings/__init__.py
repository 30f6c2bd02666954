"""Recordings of any robot at any rate: the model, the readers, the tick grid, the imported dataset.

Layers: ``recording`` (the model and its checks) <- ``tables`` / ``bag`` / ``names`` / ``mapping`` (readers)
<- ``grid`` (uniform ticks, pauses) <- ``dataset`` (on disk) <- ``importer`` / ``summary`` (the commands).
See docs/RECORDINGS.md.
"""

from tipcast.kinematics.recordings.dataset import is_dataset, read_dataset
from tipcast.kinematics.recordings.grid import Segment, grid
from tipcast.kinematics.recordings.importer import ImportOptions, import_dataset, read_recordings
from tipcast.kinematics.recordings.mapping import Mapping, load_mapping
from tipcast.kinematics.recordings.recording import Recording, RecordingError, Track

__all__ = ["ImportOptions", "Mapping", "Recording", "RecordingError", "Segment", "Track", "grid",
           "import_dataset", "is_dataset", "load_mapping", "read_dataset", "read_recordings"]
