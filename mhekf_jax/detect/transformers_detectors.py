"""Open-vocabulary detectors through transformers: Grounding DINO (+ SAM) and OWLv2.

* ``grounding-dino``: `AutoModelForZeroShotObjectDetection` + `AutoProcessor` (default
  ``IDEA-Research/grounding-dino-tiny``). Score = max over the query's tokens of the sigmoid of
  the box-token logit (as the processor's ``post_process_grounded_object_detection``).
* ``grounding-dino-sam``: the same, then SAM (`SamModel` + `SamProcessor`, default
  ``facebook/sam-vit-base``) segments each selected box, and the detection's box becomes the
  mask's tight box (x1, y1 exclusive: one past the last mask pixel). A box whose mask is empty
  keeps the Grounding DINO box. The score stays Grounding DINO's. ``keep_masks=True`` keeps
  the masks (`Detector.last_masks`).
* ``owlv2``: `Owlv2ForObjectDetection` + `Owlv2Processor` (default
  ``google/owlv2-base-patch16-ensemble``). Score = sigmoid of the box's class logit.

``resize`` sets the size the model sees: Grounding DINO's input gets the resized frame's
size (default: the processor's 800 / 1333); OWLv2's square input gets the resized long side,
rounded to its patch size, with interpolated position embeddings (default 960). SAM always
works at its own 1024 long side on the original frame. Boxes are in original pixels.

torch and transformers are imported when a detector is built, never at module import.
"""

from __future__ import annotations

import warnings

import numpy as np

from mhekf_jax.detect.detector import Detector, FrameResult, Resize, mask_box, resized_size
from mhekf_jax.detect.hub import (
    default_device,
    import_torch_transformers,
    load_config,
    load_pretrained,
)

GROUNDING_DINO_DEFAULT = "IDEA-Research/grounding-dino-tiny"
SAM_DEFAULT = "facebook/sam-vit-base"
OWLV2_DEFAULT = "google/owlv2-base-patch16-ensemble"


def grounding_dino_text(query: str) -> str:
    """Grounding DINO's prompt form: lower case, each phrase ended by a period.

    Example:
        >>> grounding_dino_text("The person in red"), grounding_dino_text("cat. dog.")
        ('the person in red.', 'cat. dog.')
    """
    text = query.strip().lower()
    return text if text.endswith(".") else text + "."


def grounding_dino_boxes(logits, pred_boxes, image_size) -> list[FrameResult]:
    """Grounding DINO's raw output as per-frame (xyxy pixel boxes, scores).

    score = max over text tokens of sigmoid(logit) (tokens outside the prompt have logit
    -inf); boxes are (cx, cy, w, h) fractions of the image. This is the processor's
    ``post_process_grounded_object_detection`` without its per-box label decoding.
    """
    w, h = image_size
    scores = logits.float().sigmoid().amax(-1).cpu().numpy().astype(np.float64)
    cx, cy, bw, bh = np.moveaxis(pred_boxes.float().cpu().numpy().astype(np.float64), -1, 0)
    boxes = np.stack([(cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h])
    boxes = np.moveaxis(boxes, 0, -1)
    return list(zip(boxes, scores, strict=True))


class _TransformersDetector(Detector):
    """Shared set-up: lazy imports of torch and transformers, and the device."""

    def __init__(self, query, *, device, **kwargs):
        super().__init__(query, **kwargs)
        self._torch, self._transformers = import_torch_transformers()
        self.device = default_device(device)

    def _to_device(self, inputs) -> dict:
        return {k: v.to(self.device) if hasattr(v, "to") else v for k, v in inputs.items()}


class SamRefiner:
    """SAM box-prompted segmentation: masks and tight boxes for given xyxy boxes.

    The image encoder runs once per batch of frames; the prompt decoder once per frame for all
    its boxes.
    """

    def __init__(self, model_id: str | None = None, *, device: str | None = None):
        torch, tf = import_torch_transformers()
        self._torch = torch
        self.model_id = model_id or SAM_DEFAULT
        self.device = default_device(device)
        where = dict(what="SAM", flag="--sam-model-id", fallback="--detector grounding-dino")
        load_config(self.model_id, "sam", **where)
        self.processor = load_pretrained(tf.SamProcessor.from_pretrained, self.model_id, **where)
        model = load_pretrained(tf.SamModel.from_pretrained, self.model_id, **where)
        self.model = model.to(self.device).eval()

    def __call__(
        self, frames: list[np.ndarray], boxes: list[np.ndarray]
    ) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Segment ``boxes[i]`` [n_i, 4] in ``frames[i]``.

        Returns:
            (tight boxes [n_i, 4] per frame, bool masks [n_i, H, W] per frame).
        """
        torch = self._torch
        out_boxes = [np.asarray(b, dtype=np.float64).reshape(-1, 4) for b in boxes]
        out_masks = [
            np.zeros((len(b), *f.shape[:2]), dtype=bool)
            for f, b in zip(frames, out_boxes, strict=True)
        ]
        todo = [i for i, b in enumerate(out_boxes) if len(b)]
        if not todo:
            return out_boxes, out_masks
        inputs = self.processor(images=[frames[i] for i in todo], return_tensors="pt")
        with torch.inference_mode():
            embeddings = self.model.get_image_embeddings(inputs["pixel_values"].to(self.device))
            for j, i in enumerate(todo):
                original = inputs["original_sizes"][j : j + 1]
                reshaped = inputs["reshaped_input_sizes"][j : j + 1]
                (oh, ow), (rh, rw) = original[0].tolist(), reshaped[0].tolist()
                scale = np.array([rw / ow, rh / oh, rw / ow, rh / oh])
                prompt = torch.as_tensor(out_boxes[i] * scale, dtype=torch.float32)[None]
                pred = self.model(
                    image_embeddings=embeddings[j : j + 1],
                    input_boxes=prompt.to(self.device),
                    multimask_output=False,
                )
                masks = self.processor.image_processor.post_process_masks(
                    pred.pred_masks.cpu(), original, reshaped
                )[0][:, 0]
                masks = np.asarray(masks.numpy(), dtype=bool)
                out_masks[i] = masks
                for k, m in enumerate(masks):
                    tight = mask_box(m)
                    if tight is not None:
                        out_boxes[i][k] = tight
        return out_boxes, out_masks


class GroundingDinoDetector(_TransformersDetector):
    """Grounding DINO open-set detector, optionally refined by SAM (see the module docstring).

    ``name`` is "grounding-dino-sam" with SAM, else "grounding-dino".

    Example (needs the weights, so not run here):
        >>> det = GroundingDinoDetector("person", sam=True)  # doctest: +SKIP
        >>> boxes, scores = det([frame])[0]  # doctest: +SKIP
    """

    name = "grounding-dino"

    def __init__(
        self,
        query: str,
        *,
        model_id: str | None = None,
        device: str | None = None,
        score_threshold: float = 0.0,
        resize: Resize = None,
        batch_size: int = 4,
        max_detections: int | None = 16,
        nms_iou: float | None = 0.7,
        sam: bool = False,
        sam_model_id: str | None = None,
        keep_masks: bool = False,
    ):
        """Load the models.

        Args:
            query: the text prompt (lower-cased and ended with "." for the model).
            model_id: hub id or folder of the Grounding DINO weights.
            device: torch device; default cuda when available, else cpu.
            sam: refine boxes with SAM.
            sam_model_id: hub id or folder of the SAM weights.
            keep_masks: keep SAM's masks in `last_masks` (needs ``sam``).
            Others: see `Detector`.

        Raises:
            DetectorUnavailable: weights or packages missing (one sentence).
        """
        super().__init__(
            query,
            device=device,
            score_threshold=score_threshold,
            resize=resize,
            batch_size=batch_size,
            max_detections=max_detections,
            nms_iou=nms_iou,
        )
        if keep_masks and not sam:
            raise ValueError("keep_masks needs SAM: use the grounding-dino-sam detector")
        tf = self._transformers
        self.name = "grounding-dino-sam" if sam else "grounding-dino"
        self.model_id = model_id or GROUNDING_DINO_DEFAULT
        where = dict(what="Grounding DINO", flag="--model-id", fallback="--detector hog")
        load_config(self.model_id, "grounding-dino", **where)
        self.processor = load_pretrained(tf.AutoProcessor.from_pretrained, self.model_id, **where)
        model = load_pretrained(
            tf.AutoModelForZeroShotObjectDetection.from_pretrained, self.model_id, **where
        )
        self.model = model.to(self.device).eval()
        self.text = grounding_dino_text(self.query)
        self.sam = SamRefiner(sam_model_id, device=self.device) if sam else None
        self.sam_model_id = self.sam.model_id if sam else None
        self.keep_masks = bool(keep_masks)
        self.makes_masks = bool(sam)

    def _detect_batch(self, frames: list[np.ndarray]) -> list[FrameResult]:
        torch = self._torch
        h, w = frames[0].shape[:2]  # one size per batch (see `Detector.__call__`)
        kwargs = {}
        if self.resize is not None:
            nw, nh = resized_size(w, h, self.resize)
            kwargs["size"] = {"shortest_edge": min(nw, nh), "longest_edge": max(nw, nh)}
        inputs = self.processor(
            images=frames, text=[self.text] * len(frames), return_tensors="pt", **kwargs
        )
        with torch.inference_mode():
            outputs = self.model(**self._to_device(inputs))
        return grounding_dino_boxes(outputs.logits, outputs.pred_boxes, (w, h))

    def _refine(self, frames, selected):
        if self.sam is None:
            return selected, None
        boxes, masks = self.sam(frames, [b for b, _ in selected])
        return [(b, s) for b, (_, s) in zip(boxes, selected, strict=True)], masks


class Owlv2Detector(_TransformersDetector):
    """OWLv2 open-vocabulary detector (see the module docstring).

    Example (needs the weights, so not run here):
        >>> det = Owlv2Detector("a person")  # doctest: +SKIP
        >>> boxes, scores = det([frame])[0]  # doctest: +SKIP
    """

    name = "owlv2"

    def __init__(
        self,
        query: str,
        *,
        model_id: str | None = None,
        device: str | None = None,
        score_threshold: float = 0.0,
        resize: Resize = None,
        batch_size: int = 4,
        max_detections: int | None = 16,
        nms_iou: float | None = 0.5,
    ):
        """Load the model.

        Args:
            query: the text prompt.
            model_id: hub id or folder of the OWLv2 weights.
            device: torch device; default cuda when available, else cpu.
            Others: see `Detector`.

        Raises:
            DetectorUnavailable: weights or packages missing (one sentence).
        """
        super().__init__(
            query,
            device=device,
            score_threshold=score_threshold,
            resize=resize,
            batch_size=batch_size,
            max_detections=max_detections,
            nms_iou=nms_iou,
        )
        tf = self._transformers
        self.model_id = model_id or OWLV2_DEFAULT
        where = dict(what="OWLv2", flag="--model-id", fallback="--detector hog")
        load_config(self.model_id, "owlv2", **where)
        self.processor = load_pretrained(tf.Owlv2Processor.from_pretrained, self.model_id, **where)
        model = load_pretrained(tf.Owlv2ForObjectDetection.from_pretrained, self.model_id, **where)
        self.model = model.to(self.device).eval()
        vision = self.model.config.vision_config
        self._native_side, self._patch = int(vision.image_size), int(vision.patch_size)
        tokenizer = self.processor.tokenizer
        limit = tokenizer.model_max_length
        if len(tokenizer(self.query)["input_ids"]) > limit:
            warnings.warn(
                f"OWLv2 reads at most {limit} tokens: the query {self.query!r} is cut short",
                UserWarning,
                stacklevel=3,
            )

    def _detect_batch(self, frames: list[np.ndarray]) -> list[FrameResult]:
        torch = self._torch
        h, w = frames[0].shape[:2]
        kwargs, forward = {}, {}
        if self.resize is not None:
            side = max(resized_size(w, h, self.resize))
            side = max(self._patch, round(side / self._patch) * self._patch)
            if side != self._native_side:
                kwargs["size"] = {"height": side, "width": side}
                forward["interpolate_pos_encoding"] = True
        inputs = self.processor(
            images=frames,
            text=[[self.query]] * len(frames),
            return_tensors="pt",
            truncation=True,
            **kwargs,
        )
        with torch.inference_mode():
            outputs = self.model(**self._to_device(inputs), **forward)
        results = self.processor.post_process_grounded_object_detection(
            outputs, threshold=self.score_threshold, target_sizes=[f.shape[:2] for f in frames]
        )
        return [
            (r["boxes"].float().cpu().numpy(), r["scores"].float().cpu().numpy()) for r in results
        ]
