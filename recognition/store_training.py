"""Pipeline configurations for descriptors read from feature stores, and classifiers sized to the library.

``vtac train`` / ``vtac evaluate --features STORE [--target-features STORE]`` train on what
``vtac featurize`` stored instead of describing clouds. :func:`config_for_stores` builds the
pipeline configuration the stores were computed for and refuses stores that do not fit
together or do not fit the pipeline asked for (another descriptor, other parameters, another
cell): a model trained on them would describe new clouds differently from its training data.
"""

from __future__ import annotations

from recognition.cache import estimator_identity
from recognition.classifiers import canonical_classifier_name, for_library_size
from recognition.composition import PipelineConfig, make_equalizer
from recognition.errors import PipelineConfigError, RecognitionError, StoreError
from recognition.pipeline import make_config, pipeline_entry
from recognition.store import Features

#: the source-only counterpart of a pipeline that needs target descriptors, for a source store alone
SOURCE_ONLY = {"touch-bridge-gfk": "touch-bridge", "tl-cmr": "cmr", "tl-cmr-plus": "cmr"}


def config_for_stores(
    source: Features,
    target: Features | None,
    *,
    pipeline: str | None = None,
    transfer: str | None = None,
    classifier: str | None = None,
    dimension: int | None = None,
) -> PipelineConfig:
    """The configuration to train on ``source`` (labelled) and ``target`` (unlabelled) store rows.

    ``pipeline`` defaults to the one the source store was featurized for (its source-only
    counterpart, :data:`SOURCE_ONLY`, without a target store). ``transfer``, ``classifier`` and
    ``dimension`` replace the pipeline's parts as on the command line.

    Raises
    ------
    StoreError
        A store of the wrong role, or stores (or a pipeline) that describe clouds differently.
    PipelineConfigError
        A pipeline that needs target descriptors without a target store.
    """
    _check_role(source, "source")
    if target is not None:
        _check_role(target, "target")
    stored = PipelineConfig.from_dict(source.config)
    if target is not None:
        other = PipelineConfig.from_dict(target.config)
        described = (stored.descriptor, stored.descriptor_params, stored.equalize)
        if (other.descriptor, other.descriptor_params, other.equalize) != described:
            raise StoreError(
                f"the source store holds {stored.descriptor} {stored.descriptor_params}, the target store "
                f"{other.descriptor} {other.descriptor_params}: featurize both for the same pipeline and cell "
                "(vtac featurize SOURCE --cell TACTILE_DIR)"
            )
    name = pipeline or str(source.manifest["pipeline"])
    if pipeline is None and target is None and pipeline_entry(name).uses_target:
        name = SOURCE_ONLY.get(name, name)
    entry = pipeline_entry(name)
    if entry.uses_target and target is None:
        raise PipelineConfigError(f"pipeline {entry.name!r} needs --target-features (a store of tactile clouds)")
    config = make_config(entry.name, descriptor=stored.descriptor, transfer=transfer, classifier=classifier,
                         equalize=stored.equalize)
    config = config.replace(descriptor_params=dict(stored.descriptor_params), equalizer_params=dict(stored.equalizer_params))
    if target is not None and entry.uses_target:
        config = entry.adapt(config, [None] * len(target.paths))  # the transfer's dimension, bounded by the target rows
    if dimension is not None and config.transfer != "none":
        config = config.replace(transfer_params={**config.transfer_params, "n_components": dimension})
    for store, role in ((source, "source"), (target, "target")):
        if store is not None:
            _check_describes_alike(config, store, role)
    return config


def _check_role(store: Features, role: str) -> None:
    if store.manifest["role"] != role:
        flag = "--features" if role == "source" else "--target-features"
        raise StoreError(f"{flag}: the store holds {store.manifest['role']} descriptors (featurized with --role "
                         f"{store.manifest['role']}), not {role} ones")


def _check_describes_alike(config: PipelineConfig, store: Features, role: str) -> None:
    """The pipeline must describe new clouds of ``role`` exactly as the store's rows were described."""
    entry = pipeline_entry(config.type)
    try:
        wanted = estimator_identity(entry.make_descriptor(config, role))
    except RecognitionError:  # the pipeline cannot even make the store's descriptor with the store's parameters
        wanted = None
    if wanted != store.manifest["descriptor"]:
        raise StoreError(
            f"the {role} store's {store.manifest['descriptor']['class'].rpartition('.')[2]} "
            f"{store.manifest['descriptor']['params']} is not what pipeline {config.type!r} computes for {role} clouds "
            f"({wanted['params'] if wanted else 'not this descriptor'}); featurize both stores for the same pipeline and cell "
            "(vtac featurize --pipeline P --cell TACTILE_DIR)"
        )
    if estimator_identity(make_equalizer(config)) != store.manifest.get("equalizer"):
        raise StoreError(f"the {role} store was equalized otherwise than pipeline {config.type!r} equalizes")


def sized_classifier(config: PipelineConfig, n_samples: int, n_classes: int) -> tuple[PipelineConfig, str | None]:
    """``config`` with its classifier replaced past the exact classifiers' sizes, and a note saying so (or ``None``)."""
    chosen = for_library_size(config.classifier, n_samples, n_classes)
    if chosen == canonical_classifier_name(config.classifier):
        return config, None
    note = (f"{n_samples} source clouds of {n_classes} classes: {chosen} instead of {config.classifier} "
            f"(past its exact size, docs/scale.md; give --classifier {config.classifier} to keep it)")
    return config.replace(classifier=chosen, classifier_params={}), note
