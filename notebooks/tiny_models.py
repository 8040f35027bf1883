"""Tiny random-weight Grounding DINO, SAM and OWLv2, saved as local model folders.

`05_open_vocabulary_detectors` falls back to these when the real weights are not available
(no network, nothing in the Hugging Face cache). They are built from configs on the spot,
exactly like the real models' architectures but a few thousand parameters large, and saved
with their processors, so `mhekf_jax.detect.make_detector(..., model_id=folder)` loads them
through the same code path as the real weights. Their boxes and scores are random: they
show the plumbing, not accuracy. The recipe is the one of `tests/test_detect_models.py`
(transformers 5: tokenizers take ``vocab=`` / ``merges=``; Grounding DINO wants ``d_model``
divisible by 32, at least 2 decoder layers and 3 feature levels; OWLv2 reads a query whose
first token id is 0 as padding).

Example:
    >>> folders = build_all("/tmp/tiny")  # doctest: +SKIP
    >>> sorted(folders)  # doctest: +SKIP
    ['grounding-dino', 'owlv2', 'sam']
"""

from __future__ import annotations

import string
from pathlib import Path


def grounding_dino(path: Path) -> Path:
    """Grounding DINO: ResNet backbone (no timm), one-layer BERT text encoder."""
    import torch
    import transformers as tf

    torch.manual_seed(0)
    words = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", "a", "person", "face", "red"]
    tokenizer = tf.BertTokenizer(vocab={w: i for i, w in enumerate(words)})
    backbone = tf.ResNetConfig(embedding_size=8, hidden_sizes=[8, 16, 32, 32], depths=[1] * 4,
                               out_features=["stage2", "stage3", "stage4"])
    text = tf.BertConfig(vocab_size=len(words), hidden_size=32, num_hidden_layers=1,
                         num_attention_heads=2, intermediate_size=32, max_position_embeddings=32)
    config = tf.GroundingDinoConfig(
        backbone_config=backbone, text_config=text, use_timm_backbone=False, d_model=32,
        encoder_layers=1, decoder_layers=2, encoder_ffn_dim=32, decoder_ffn_dim=32,
        encoder_attention_heads=2, decoder_attention_heads=2, num_queries=12,
        num_feature_levels=3, encoder_n_points=2, decoder_n_points=2, max_text_len=16,
    )
    images = tf.GroundingDinoImageProcessorPil(size={"shortest_edge": 64, "longest_edge": 96})
    tf.GroundingDinoForObjectDetection(config).save_pretrained(path)
    tf.GroundingDinoProcessor(image_processor=images, tokenizer=tokenizer).save_pretrained(path)
    return path


def sam(path: Path) -> Path:
    """SAM at a 64 px input (4 x 4 image embeddings, 16 x 16 low-resolution masks)."""
    import torch
    import transformers as tf

    torch.manual_seed(0)
    config = tf.SamConfig(
        vision_config=dict(hidden_size=16, output_channels=8, num_hidden_layers=2,
                           num_attention_heads=2, image_size=64, patch_size=16, window_size=2,
                           global_attn_indexes=[1], num_pos_feats=4, mlp_dim=16),
        prompt_encoder_config=dict(hidden_size=8, image_size=64, patch_size=16),
        mask_decoder_config=dict(hidden_size=8, mlp_dim=16, num_attention_heads=2,
                                 iou_head_hidden_dim=8),
    )
    images = tf.SamImageProcessorPil(
        size={"longest_edge": 64}, pad_size={"height": 64, "width": 64},
        mask_size={"longest_edge": 16}, mask_pad_size={"height": 16, "width": 16},
    )
    tf.SamModel(config).save_pretrained(path)
    tf.SamProcessor(image_processor=images).save_pretrained(path)
    return path


def owlv2(path: Path) -> Path:
    """OWLv2 with a character-level CLIP vocabulary ("!", id 0, is the padding token)."""
    import torch
    import transformers as tf

    torch.manual_seed(0)
    tokens = ["!", *string.ascii_lowercase, *(c + "</w>" for c in string.ascii_lowercase)]
    tokens += ["<|startoftext|>", "<|endoftext|>"]
    tokenizer = tf.CLIPTokenizer(
        vocab={t: i for i, t in enumerate(tokens)}, merges=[], bos_token="<|startoftext|>",
        eos_token="<|endoftext|>", unk_token="<|endoftext|>", pad_token="!",
        model_max_length=16,
    )
    n = len(tokens)
    config = tf.Owlv2Config(
        text_config=dict(vocab_size=n, hidden_size=32, intermediate_size=32, num_hidden_layers=1,
                         num_attention_heads=2, max_position_embeddings=16, bos_token_id=n - 2,
                         eos_token_id=n - 1, pad_token_id=0),
        vision_config=dict(hidden_size=32, intermediate_size=32, num_hidden_layers=1,
                           num_attention_heads=2, image_size=64, patch_size=16),
        projection_dim=32,
    )
    images = tf.Owlv2ImageProcessorPil(size={"height": 64, "width": 64})
    tf.Owlv2ForObjectDetection(config).save_pretrained(path)
    tf.Owlv2Processor(image_processor=images, tokenizer=tokenizer).save_pretrained(path)
    return path


BUILDERS = {"grounding-dino": grounding_dino, "sam": sam, "owlv2": owlv2}


def build(name: str, root: str | Path) -> str:
    """The folder of the tiny ``name`` model under ``root``, built once (then reused)."""
    path = Path(root) / f"tiny-{name}"
    if not (path / "config.json").exists():
        path.mkdir(parents=True, exist_ok=True)
        BUILDERS[name](path)
    return str(path)


def build_all(root: str | Path) -> dict[str, str]:
    return {name: build(name, root) for name in BUILDERS}
