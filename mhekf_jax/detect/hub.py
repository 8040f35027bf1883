"""Loading transformers weights from a hub id or a local folder, with one-sentence errors.

`load_pretrained` tries, in order: a local folder (when ``model_id`` names an existing
directory or looks like a path), the local Hugging Face cache (``local_files_only=True``), and
only then the network, after a quick check that the hub answers at all. Offline
(``HF_HUB_OFFLINE=1``, or the hub host unreachable) it raises `DetectorUnavailable` at once
with one sentence saying how to provide the weights, instead of retrying for minutes and
ending in a hub traceback.
"""

from __future__ import annotations

import os
import re
import socket
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlparse

from mhekf_jax.detect.detector import DetectorUnavailable

_TRUE = {"1", "on", "yes", "true"}
_LOAD_ERRORS = (OSError, ValueError, KeyError, TypeError, AttributeError, RuntimeError)


def import_torch_transformers():
    """Return (torch, transformers), or raise `DetectorUnavailable` saying what to install."""
    try:
        import torch
        import transformers
    except ImportError as e:
        raise DetectorUnavailable(
            f"this detector needs torch and transformers ({e.name} is missing): "
            f"pip install torch==2.13.0 transformers, or use --detector hog"
        ) from None
    return torch, transformers


def default_device(device: str | None = None) -> str:
    """``device`` if given, else "cuda" when torch sees a GPU, else "cpu"."""
    if device:
        return str(device)
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def hub_offline() -> bool:
    """Whether the user switched the Hugging Face hub off (HF_HUB_OFFLINE, TRANSFORMERS_OFFLINE)."""
    names = ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")
    if any(os.environ.get(k, "").strip().lower() in _TRUE for k in names):
        return True
    try:
        from huggingface_hub import constants

        return bool(constants.HF_HUB_OFFLINE)
    except (ImportError, AttributeError):
        return False


def hub_reachable(timeout: float = 3.0) -> bool:
    """Whether a TCP connection to the hub endpoint opens within ``timeout`` seconds.

    Behind a proxy a direct connection says nothing, so the answer is then True (let the
    hub client try).
    """
    if any(os.environ.get(k) for k in ("HTTPS_PROXY", "https_proxy", "ALL_PROXY", "all_proxy")):
        return True
    endpoint = os.environ.get("HF_ENDPOINT", "https://huggingface.co")
    url = urlparse(endpoint)
    host = url.hostname or "huggingface.co"
    port = url.port or (80 if url.scheme == "http" else 443)
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def looks_like_path(model_id: str) -> bool:
    """True for ids that can only be a filesystem path (a hub id is ``name`` or ``org/name``)."""
    return (
        model_id.startswith(("/", "./", "../", "~", "\\"))
        or model_id.count("/") > 1
        or "\\" in model_id
        or (len(model_id) > 1 and model_id[1] == ":")
        or Path(model_id).expanduser().exists()
    )


def _reason(e: BaseException) -> str:
    """A short, URL-free summary of a loading error, to end one of our sentences."""
    text = " ".join(str(e).split())
    parts = [p.strip().rstrip(".") for p in re.split(r"(?<=\.) ", text)]
    parts = [p for p in parts if p and "http" not in p]
    text = "; ".join(parts) or type(e).__name__
    return text if len(text) <= 200 else text[:197] + "..."


def offline_message(what: str, model_id: str, flag: str, fallback: str) -> str:
    """The one sentence shown when weights are missing offline."""
    local = model_id.rsplit("/", 1)[-1]
    return (
        f"{what} weights {model_id!r} are not available offline: download them on a machine "
        f"with network (hf download {model_id} --local-dir {local}) and pass {flag} "
        f"/path/to/{local}, or use {fallback}"
    )


def load_pretrained(
    load: Callable[..., object],
    model_id: str,
    *,
    what: str,
    flag: str = "--model-id",
    fallback: str = "--detector hog",
) -> object:
    """Call ``load(model_id, ...)`` (a ``from_pretrained``) with one-sentence failures.

    Args:
        load: e.g. ``AutoProcessor.from_pretrained``.
        model_id: a hub id or a local folder.
        what: the model's name in messages ("Grounding DINO").
        flag: the command-line option that passes a folder.
        fallback: the alternative offered when the weights are missing.

    Raises:
        DetectorUnavailable: the folder is missing or broken, the weights are not cached and
            the hub is offline or unreachable, or the download fails.
    """
    if looks_like_path(model_id):
        path = Path(model_id).expanduser()
        if not path.is_dir():
            raise DetectorUnavailable(
                f"{what} folder {model_id!r} does not exist: pass {flag} a folder holding the "
                f"downloaded weights (config.json, model.safetensors, ...), or use {fallback}"
            )
        try:
            return load(str(path))
        except _LOAD_ERRORS as e:
            raise DetectorUnavailable(
                f"{what} could not be loaded from folder {model_id!r}: {_reason(e)}"
            ) from None
    try:
        return load(model_id, local_files_only=True)
    except _LOAD_ERRORS:
        pass  # not in the cache: try the network below
    if hub_offline() or not hub_reachable():
        raise DetectorUnavailable(offline_message(what, model_id, flag, fallback))
    try:
        return load(model_id)
    except _LOAD_ERRORS as e:
        raise DetectorUnavailable(
            f"{what} weights {model_id!r} could not be downloaded ({_reason(e)}): check the id "
            f"given to {flag}, or use {fallback}"
        ) from None


def load_config(model_id: str, model_type: str, *, what: str, **where) -> object:
    """Load the model's config (through `load_pretrained`) and check its ``model_type``.

    Done before anything else, so a folder of another model is refused before its weights
    load (transformers would build a default-size model of the wrong kind around them).

    Raises:
        DetectorUnavailable: as `load_pretrained`, or the config is of another model type.
    """
    from transformers import AutoConfig

    flag = where.get("flag", "--model-id")
    path = Path(model_id).expanduser()
    if looks_like_path(model_id) and path.is_dir() and not (path / "config.json").is_file():
        raise DetectorUnavailable(
            f"{what} folder {model_id!r} has no config.json: pass {flag} a folder holding the "
            f"downloaded weights (hf download <model id> --local-dir <folder>)"
        )
    config = load_pretrained(AutoConfig.from_pretrained, model_id, what=what, **where)
    found = getattr(config, "model_type", None)
    if found != model_type:
        raise DetectorUnavailable(
            f"{model_id!r} holds a {found!r} model, not {what} ({model_type!r}): pass {flag} "
            f"the {what} weights"
        )
    return config
