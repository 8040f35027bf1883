"""Transformers detectors: tiny random-weight Grounding DINO, OWLv2 and SAM built from configs,
saved to folders and loaded by `make_detector(..., model_id=folder)` (the real models' path);
and the one-sentence errors when weights are missing offline. No network: HF_HUB_OFFLINE=1."""

from __future__ import annotations

import importlib.util
import os
import string

import numpy as np
import pytest

from mhekf_jax.detect import DetectorUnavailable, detect_frames, load_masks, make_detector
from mhekf_jax.detect.detector import mask_box
from mhekf_jax.detect.transformers_detectors import grounding_dino_boxes

os.environ["HF_HUB_OFFLINE"] = "1"  # before transformers is first imported (in a fixture)

# found, not imported: torch and transformers are slow to import, and every test worker
# collects this module, including those that run none of its tests (the fixtures import
# them). Installed but broken, they now fail the tests instead of skipping them.
for _name in ("torch", "transformers"):
    if importlib.util.find_spec(_name) is None:
        pytest.skip(f"could not find {_name!r}", allow_module_level=True)

W, H = 120, 80  # frame size


@pytest.fixture(autouse=True)
def offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Tiny models gain nothing from threads, and on shared cores spinning threads cost."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def frames():
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(3)]


@pytest.fixture(scope="module")
def gdino_dir(tmp_path_factory):
    """Grounding DINO: ResNet backbone (transformers-native, no timm), BERT text encoder."""
    import torch
    import transformers as tf

    torch.manual_seed(0)
    words = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "a", "person", "face", "red"]
    tokenizer = tf.BertTokenizer(vocab={w: i for i, w in enumerate(words)})
    backbone = tf.ResNetConfig(
        embedding_size=8,
        hidden_sizes=[8, 16, 32, 32],
        depths=[1, 1, 1, 1],
        out_features=["stage2", "stage3", "stage4"],
    )
    text = tf.BertConfig(
        vocab_size=len(words),
        hidden_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=32,
        max_position_embeddings=32,
    )
    config = tf.GroundingDinoConfig(
        backbone_config=backbone,
        text_config=text,
        use_timm_backbone=False,
        d_model=32,
        encoder_layers=1,
        decoder_layers=2,
        encoder_ffn_dim=32,
        decoder_ffn_dim=32,
        encoder_attention_heads=2,
        decoder_attention_heads=2,
        num_queries=12,
        num_feature_levels=3,
        encoder_n_points=2,
        decoder_n_points=2,
        max_text_len=16,
    )
    images = tf.GroundingDinoImageProcessorPil(size={"shortest_edge": 64, "longest_edge": 96})
    path = tmp_path_factory.mktemp("grounding-dino-tiny")
    tf.GroundingDinoForObjectDetection(config).save_pretrained(path)
    tf.GroundingDinoProcessor(image_processor=images, tokenizer=tokenizer).save_pretrained(path)
    return str(path)


@pytest.fixture(scope="module")
def owlv2_dir(tmp_path_factory):
    """OWLv2 with a character-level CLIP BPE vocabulary; "!" (id 0) is padding, so a real query
    never starts with id 0 (OWLv2 reads that as an empty query)."""
    import torch
    import transformers as tf

    torch.manual_seed(0)
    tokens = ["!", *string.ascii_lowercase, *(c + "</w>" for c in string.ascii_lowercase)]
    tokens += ["<|startoftext|>", "<|endoftext|>"]
    tokenizer = tf.CLIPTokenizer(
        vocab={t: i for i, t in enumerate(tokens)},
        merges=[],
        bos_token="<|startoftext|>",
        eos_token="<|endoftext|>",
        unk_token="<|endoftext|>",
        pad_token="!",
        model_max_length=16,
    )
    n = len(tokens)
    config = tf.Owlv2Config(
        text_config=dict(
            vocab_size=n,
            hidden_size=32,
            intermediate_size=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            max_position_embeddings=16,
            bos_token_id=n - 2,
            eos_token_id=n - 1,
            pad_token_id=0,
        ),
        vision_config=dict(
            hidden_size=32,
            intermediate_size=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            image_size=64,
            patch_size=16,
        ),
        projection_dim=32,
    )
    images = tf.Owlv2ImageProcessorPil(size={"height": 64, "width": 64})
    path = tmp_path_factory.mktemp("owlv2-tiny")
    tf.Owlv2ForObjectDetection(config).save_pretrained(path)
    tf.Owlv2Processor(image_processor=images, tokenizer=tokenizer).save_pretrained(path)
    return str(path)


@pytest.fixture(scope="module")
def sam_dir(tmp_path_factory):
    """SAM at 64 px input (4 x 4 embeddings, 16 x 16 low-res masks)."""
    import torch
    import transformers as tf

    torch.manual_seed(0)
    config = tf.SamConfig(
        vision_config=dict(
            hidden_size=16,
            output_channels=8,
            num_hidden_layers=2,
            num_attention_heads=2,
            image_size=64,
            patch_size=16,
            window_size=2,
            global_attn_indexes=[1],
            num_pos_feats=4,
            mlp_dim=16,
        ),
        prompt_encoder_config=dict(hidden_size=8, image_size=64, patch_size=16),
        mask_decoder_config=dict(
            hidden_size=8, mlp_dim=16, num_attention_heads=2, iou_head_hidden_dim=8
        ),
    )
    images = tf.SamImageProcessorPil(
        size={"longest_edge": 64},
        pad_size={"height": 64, "width": 64},
        mask_size={"longest_edge": 16},
        mask_pad_size={"height": 16, "width": 16},
    )
    path = tmp_path_factory.mktemp("sam-tiny")
    tf.SamModel(config).save_pretrained(path)
    tf.SamProcessor(image_processor=images).save_pretrained(path)
    return str(path)


def check_results(results, n_frames):
    assert len(results) == n_frames
    for boxes, scores in results:
        assert boxes.shape == (len(scores), 4) and boxes.dtype == np.float64
        assert np.all((scores > 0) & (scores <= 1)) and np.all(np.diff(scores) <= 0)
        assert np.all((boxes >= 0) & (boxes <= [W, H, W, H]))
        assert np.all(boxes[:, 2:] > boxes[:, :2])


def spy_on_model(det):
    """Record the pixel_values shape of every forward pass of ``det.model``."""
    shapes, model = [], det.model

    def forward(**kwargs):
        shapes.append(tuple(kwargs["pixel_values"].shape))
        return model(**kwargs)

    det.model = forward
    return shapes


# -- Grounding DINO --------------------------------------------------------------------


def test_grounding_dino_from_folder_gives_valid_detections(gdino_dir, frames):
    det = make_detector("grounding-dino", "a person", model_id=gdino_dir, batch_size=2)
    assert (det.name, det.device, det.model_id) == ("grounding-dino", "cpu", gdino_dir)
    shapes = spy_on_model(det)
    dets = detect_frames(frames, det, image_size=(W, H), fps=24, progress=False)
    assert [s[0] for s in shapes] == [2, 1] and shapes[0][2:] == (64, 96)
    assert dets.num_frames == 3 and dets.detector == "grounding-dino" and dets.query == "a person"
    assert dets.valid.any() and dets.max_detections <= 16
    direct = det(frames)
    check_results(direct, 3)
    for t in range(3):
        assert np.allclose(dets.frame(t)[1], direct[t][1])


def test_grounding_dino_scores_and_boxes_match_the_processor_post_processing(gdino_dir, frames):
    import torch

    det = make_detector("grounding-dino", "a person", model_id=gdino_dir)
    inputs = det.processor(images=frames[:2], text=["a person."] * 2, return_tensors="pt")
    with torch.inference_mode():
        outputs = det.model(**inputs)
    ours = grounding_dino_boxes(outputs.logits, outputs.pred_boxes, (W, H))
    theirs = det.processor.post_process_grounded_object_detection(
        outputs, inputs["input_ids"], threshold=-1.0, text_threshold=0.0, target_sizes=[(H, W)] * 2
    )
    for (boxes, scores), r in zip(ours, theirs, strict=True):
        assert np.allclose(scores, r["scores"].numpy(), atol=1e-6)
        assert np.allclose(boxes, r["boxes"].numpy(), atol=1e-4)


def test_grounding_dino_resize_sets_the_model_input_and_keeps_original_pixels(gdino_dir, frames):
    det = make_detector("grounding-dino", "person", model_id=gdino_dir, resize=0.5)
    shapes = spy_on_model(det)
    check_results(det(frames[:1]), 1)
    assert shapes[0][2:] == (40, 60)


def test_grounding_dino_sam_boxes_are_the_tight_boxes_of_kept_masks(gdino_dir, sam_dir, frames):
    det = make_detector(
        "grounding-dino-sam",
        "a person",
        model_id=gdino_dir,
        sam_model_id=sam_dir,
        keep_masks=True,
        max_detections=4,
        batch_size=2,
    )
    plain = make_detector("grounding-dino", "a person", model_id=gdino_dir, max_detections=4)
    results = det(frames)
    check_results(results, 3)
    assert len(det.last_masks) == 3
    for (boxes, scores), masks, (raw_boxes, raw_scores) in zip(
        results, det.last_masks, plain(frames), strict=True
    ):
        assert masks.shape == (len(boxes), H, W) and masks.dtype == bool
        assert np.allclose(scores, raw_scores)  # the score stays Grounding DINO's
        for box, mask, raw in zip(boxes, masks, raw_boxes, strict=True):
            tight = mask_box(mask)
            assert np.allclose(box, raw if tight is None else tight)


def test_grounding_dino_sam_writes_masks_beside_detections(gdino_dir, sam_dir, frames, tmp_path):
    det = make_detector(
        "grounding-dino-sam",
        "face",
        model_id=gdino_dir,
        sam_model_id=sam_dir,
        keep_masks=True,
        max_detections=3,
    )
    dets = detect_frames(
        frames[:2],
        det,
        image_size=(W, H),
        fps=30,
        progress=False,
        out_path=tmp_path / "d.npz",
        masks_path=tmp_path / "m.npz",
    )
    store = load_masks(tmp_path / "m.npz")
    assert store.num_frames == 2
    for t in range(2):  # one batch of 2 frames: last_masks holds both
        assert store.frame(t).shape == (int(dets.valid[t].sum()), H, W)
        assert np.array_equal(store.frame(t), det.last_masks[t])


# -- OWLv2 -------------------------------------------------------------------------------


@pytest.mark.parametrize("resize, side", [(None, 64), (1.0, 128), (2.0, 240)])
def test_owlv2_from_folder_gives_valid_detections(owlv2_dir, frames, resize, side):
    det = make_detector("owlv2", "a person", model_id=owlv2_dir, resize=resize)
    shapes = spy_on_model(det)
    results = det(frames[:2])
    check_results(results, 2)
    assert shapes == [(2, 3, side, side)]
    assert sum(len(s) for _, s in results) > 0  # the query was not read as padding


def test_owlv2_detect_frames_records_the_detector(owlv2_dir, frames):
    det = make_detector("owlv2", "face", model_id=owlv2_dir, score_threshold=0.3)
    dets = detect_frames(frames, det, image_size=(W, H), fps=30, progress=False)
    assert dets.detector == "owlv2" and dets.num_frames == 3
    assert np.all(dets.scores[dets.valid] > 0.3)


# -- missing weights -----------------------------------------------------------------------


def assert_one_sentence(e: DetectorUnavailable):
    text = str(e)
    assert "\n" not in text and "Traceback" not in text and "huggingface.co" not in text
    assert e.__cause__ is None and (e.__context__ is None or e.__suppress_context__)


@pytest.mark.parametrize("name, what", [("grounding-dino", "Grounding DINO"), ("owlv2", "OWLv2")])
def test_missing_hub_weights_offline_say_how_to_provide_them(name, what):
    with pytest.raises(DetectorUnavailable) as e:
        make_detector(name, "person", model_id="no-such-org/no-such-model")
    assert str(e.value).startswith(
        f"{what} weights 'no-such-org/no-such-model' are not available offline: download them "
        f"on a machine with network (hf download no-such-org/no-such-model --local-dir "
        f"no-such-model) and pass --model-id /path/to/no-such-model, or use --detector hog"
    )
    assert_one_sentence(e.value)


def test_missing_sam_weights_offline_name_the_sam_option(gdino_dir):
    with pytest.raises(DetectorUnavailable) as e:
        make_detector(
            "grounding-dino-sam", "person", model_id=gdino_dir, sam_model_id="no-org/no-sam"
        )
    assert "SAM weights 'no-org/no-sam' are not available offline" in str(e.value)
    assert "--sam-model-id" in str(e.value) and "--detector grounding-dino" in str(e.value)
    assert_one_sentence(e.value)


def test_missing_local_folder_is_named(tmp_path):
    with pytest.raises(DetectorUnavailable, match="Grounding DINO folder .* does not exist") as e:
        make_detector("grounding-dino", "person", model_id=str(tmp_path / "nope"))
    assert_one_sentence(e.value)


def test_folder_without_a_model_is_named(tmp_path):
    with pytest.raises(DetectorUnavailable, match="OWLv2 folder .* has no config.json") as e:
        make_detector("owlv2", "person", model_id=str(tmp_path))
    assert_one_sentence(e.value)


def test_keep_masks_without_sam_is_refused(gdino_dir):
    with pytest.raises(ValueError, match="keep_masks needs SAM"):
        make_detector("grounding-dino", "person", model_id=gdino_dir, keep_masks=True)


@pytest.mark.parametrize("name, other", [("grounding-dino", "owlv2"), ("owlv2", "grounding-dino")])
def test_a_folder_of_another_model_is_refused(name, other, gdino_dir, owlv2_dir):
    folder = {"grounding-dino": gdino_dir, "owlv2": owlv2_dir}[other]
    with pytest.raises(DetectorUnavailable) as e:
        make_detector(name, "person", model_id=folder)
    assert_one_sentence(e.value)


def test_folder_with_a_config_but_no_weights_cannot_be_loaded(gdino_dir, tmp_path):
    import shutil

    shutil.copy(os.path.join(gdino_dir, "config.json"), tmp_path)
    with pytest.raises(DetectorUnavailable, match="Grounding DINO could not be loaded from") as e:
        make_detector("grounding-dino", "person", model_id=str(tmp_path))
    assert_one_sentence(e.value)


@pytest.mark.parametrize("name", ["grounding-dino", "owlv2"])
def test_frames_of_two_sizes_in_one_call_keep_their_own_pixels(name, gdino_dir, owlv2_dir, frames):
    folder = {"grounding-dino": gdino_dir, "owlv2": owlv2_dir}[name]
    det = make_detector(name, "a person", model_id=folder)
    small = np.ascontiguousarray(frames[0][:40, :60])
    results = det([frames[0], small])
    check_results(results[:1], 1)
    boxes, _ = results[1]
    assert np.all(boxes <= [60, 40, 60, 40])


def test_unreachable_hub_gives_the_offline_sentence_without_waiting(monkeypatch):
    from mhekf_jax.detect import hub

    monkeypatch.delenv("HF_HUB_OFFLINE")
    monkeypatch.setattr(hub, "hub_offline", lambda: False)
    monkeypatch.setattr(hub, "hub_reachable", lambda timeout=3.0: False)
    with pytest.raises(DetectorUnavailable, match="'no-org/no-model' are not available offline"):
        make_detector("owlv2", "person", model_id="no-org/no-model")


def test_load_errors_are_summarised_without_urls():
    from mhekf_jax.detect.hub import _reason, looks_like_path

    e = OSError(
        "Can't load x for 'y'. If you were trying to load it from 'https://huggingface.co/models',"
        " make sure. Otherwise, make sure 'y' is right."
    )
    assert _reason(e) == "Can't load x for 'y'; Otherwise, make sure 'y' is right"
    assert looks_like_path("./m") and looks_like_path("/a/b") and looks_like_path("a/b/c")
    assert not looks_like_path("IDEA-Research/grounding-dino-tiny")


def test_owlv2_long_query_is_cut_to_its_token_limit_with_a_warning(owlv2_dir, frames):
    with pytest.warns(UserWarning, match="OWLv2 reads at most 16 tokens"):
        det = make_detector("owlv2", "the person in the red shirt", model_id=owlv2_dir)
    check_results(det(frames[:1]), 1)
