"""Recordings of any robot at any rate: the model, the readers, the tick grid, the imported dataset.

Layers: ``recording`` (the model and its checks) <- ``tables`` / ``bag`` / ``names`` / ``mapping`` (readers)
<- ``grid`` (uniform ticks, pauses) <- ``dataset`` (on disk) <- ``importer`` / ``summary`` (the commands).
See docs/RECORDINGS.md.
"""

from tipcast.data.dataset import is_dataset, read_dataset
from tipcast.data.grid import Segment, grid
from tipcast.data.importer import ImportOptions, import_dataset, read_recordings
from tipcast.data.mapping import Mapping, load_mapping
from tipcast.data.recording import Recording, RecordingError, Track

__all__ = ["ImportOptions", "Mapping", "Recording", "RecordingError", "Segment", "Track", "grid",
           "import_dataset", "is_dataset", "load_mapping", "read_dataset", "read_recordings"]
