"""Typed errors (and warnings) of the recognition layer."""

from __future__ import annotations


class RecognitionError(Exception):
    """Base of every error raised by :mod:`recognition`."""


class CloudError(RecognitionError):
    """A file is not a usable point cloud (unreadable, malformed, empty, unknown format)."""


class DegenerateCloudError(CloudError):
    """A cloud has no shape to recognise: too few points, all coincident or collinear, or spanning kilometres."""


class DatasetError(RecognitionError):
    """A dataset directory does not follow ``DIR/<label>/<file>.<ext>``."""


class InsufficientSamplesError(RecognitionError):
    """A domain has too few samples for the requested subspace dimension (needs at least d + 1)."""


class UnknownNameError(RecognitionError):
    """A descriptor, transfer method, classifier or pipeline name is not in its registry."""


class PipelineConfigError(RecognitionError):
    """A pipeline configuration is inconsistent (e.g. a transfer method with a source-only pipeline)."""


class ModelError(RecognitionError):
    """A model file is missing, corrupt, or does not reproduce the state it was saved with."""


class ModelVersionError(ModelError):
    """A model file was written by another software or file-format version."""


class CacheError(RecognitionError):
    """The descriptor cache directory cannot be used."""


class WorkerError(RecognitionError):
    """Descriptor worker processes died or could not be started."""


class StoreError(RecognitionError):
    """A feature store cannot be read or written, or does not hold what was asked for."""


class StoreVersionError(StoreError):
    """A feature store's values were computed by another descriptor (software) or store-format version."""


class ClusterError(WorkerError):
    """A Dask scheduler cannot be reached, or the cluster lost the work it was given."""


class RecognitionWarning(UserWarning):
    """A result is still valid but a user should know how it was obtained (a cap applied, an entry recomputed).

    ``vtac`` prints each as one line on stderr (``vtac CMD: warning: ...``).
    """


class CacheWarning(RecognitionWarning):
    """A descriptor-cache entry failed verification (poisoned or damaged) and was recomputed."""
