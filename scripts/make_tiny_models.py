#!/usr/bin/env python3
"""Builds the tiny ONNX models that tests/onnx.rs runs through the real decoding code.

They carry exactly the input/output names, types and layouts of the real exports (DINOv2 as
Hugging Face/optimum writes it, SAM's encoder as samexporter writes it, SAM's decoder as
segment-anything's scripts/export_onnx_model.py writes it), but compute something simple and
known, so a test can tell where a token or a mask must land:

  tiny_dinov2.onnx          pixel_values [1,3,224,224] -> last_hidden_state [1,1+4+256,8]
                            (CLS, 4 register tokens, 16x16 patch tokens); a patch token is a
                            fixed linear function of the mean colour of its 14x14 patch.
  tiny_dinov2_dynamic.onnx  the same without registers and with dynamic H, W.
  tiny_sam_encoder.onnx     input_image [1,3,1024,1024] (normalised NCHW) -> image_embeddings
                            [1,256,64,64]: 16x16 average pooling, then a fixed 1x1 conv.
  tiny_sam_encoder_hwc.onnx input_image [h,w,3] raw float pixels (samexporter --use-preprocess:
                            normalisation and padding inside the model), same embeddings.
  tiny_sam_decoder.onnx     the official decoder signature; the three masks are logits of
                            disks of radius 8, 16, 32 low-res pixels around the first point,
                            computed in the 256x256 low-res frame and post-processed exactly
                            as the exporter does (upsample to 1024, crop the padding, resize
                            to orig_im_size). iou_predictions = [0.9, 0.8, 0.7] while the
                            prompt is one point plus the (0,0)/-1 padding point; it moves
                            off those values otherwise, so a test sees a missing padding point.
  tiny_sam_decoder_lowres.onnx  like the real exporter with return_single_mask=False: four
                            masks (token 0 the single-mask output, a decoy), returned at the
                            256x256 low-res size, so the caller must drop token 0 and resize.

Run:  python3 scripts/make_tiny_models.py  (needs `pip install onnx numpy`); writes into
tests/data/onnx/. Deterministic: fixed weights from a seeded generator.
"""

import os

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
OUT_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "data", "onnx")
rng = np.random.default_rng(20240611)

PATCH = 14
DIM = 8
SAM_SIDE = 1024
LOWRES = 256
SAM_MEAN = np.array([123.675, 116.28, 103.53], dtype=np.float32)
SAM_STD = np.array([58.395, 57.12, 57.375], dtype=np.float32)
RADII = [8.0, 16.0, 32.0]
IOU_BASE = [0.9, 0.8, 0.7]
# One set of encoder weights for both encoder layouts, so a test can compare their embeddings.
EMBED_W = rng.normal(size=(256, 3, 1, 1)).astype(np.float32)
EMBED_B = (rng.normal(size=(256,)) * 0.1).astype(np.float32)


def const(name, array, dtype=np.float32):
    return numpy_helper.from_array(np.asarray(array, dtype=dtype), name=name)


def save(graph, filename):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8
    onnx.checker.check_model(model, full_check=True)
    path = os.path.join(OUT_DIR, filename)
    onnx.save(model, path)
    print(f"wrote {path} ({os.path.getsize(path)} bytes)")


def patch_embedding_weights():
    # Channels 0-2: mean of R, G, B over the patch; 3-5: colour differences; 6: luma with a
    # minus sign; 7: a bias-only channel. Any colour change moves the token's direction.
    w = np.zeros((DIM, 3, PATCH, PATCH), dtype=np.float32)
    area = float(PATCH * PATCH)
    for c in range(3):
        w[c, c] = 1.0 / area
    for k, (a, b) in enumerate([(0, 1), (1, 2), (2, 0)]):
        w[3 + k, a] = 1.0 / area
        w[3 + k, b] = -1.0 / area
    w[6, :] = -1.0 / (3.0 * area)
    bias = np.zeros(DIM, dtype=np.float32)
    bias[7] = 0.5
    return w, bias


def dinov2(filename, registers, static):
    h, w = (224, 224) if static else ("height", "width")
    grid = (224 // PATCH) ** 2 if static else "num_patches"
    tokens = 1 + registers + grid if static else "sequence_length"
    conv_w, conv_b = patch_embedding_weights()
    # CLS and registers: fixed, unlike any patch token, so mistaking one for a patch shows.
    extra = rng.normal(size=(1, 1 + registers, DIM)).astype(np.float32)
    nodes = [
        helper.make_node("Conv", ["pixel_values", "patch_w", "patch_b"], ["patches"],
                         kernel_shape=[PATCH, PATCH], strides=[PATCH, PATCH]),
        helper.make_node("Reshape", ["patches", "flat_shape"], ["flat"]),
        helper.make_node("Transpose", ["flat"], ["patch_tokens"], perm=[0, 2, 1]),
        helper.make_node("Concat", ["extra_tokens", "patch_tokens"], ["last_hidden_state"], axis=1),
        helper.make_node("ReduceMean", ["last_hidden_state"], ["pooler_output"], axes=[1], keepdims=0),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_dinov2",
        [helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, [1, 3, h, w])],
        [
            helper.make_tensor_value_info("last_hidden_state", TensorProto.FLOAT, [1, tokens, DIM]),
            helper.make_tensor_value_info("pooler_output", TensorProto.FLOAT, [1, DIM]),
        ],
        initializer=[
            const("patch_w", conv_w),
            const("patch_b", conv_b),
            const("flat_shape", [1, DIM, -1], np.int64),
            const("extra_tokens", extra),
        ],
    )
    save(graph, filename)


def sam_embedding_tail(nodes, inits, src):
    """src: normalised, padded [1,3,1024,1024] -> image_embeddings [1,256,64,64]."""
    inits.append(const("embed_w", EMBED_W))
    inits.append(const("embed_b", EMBED_B))
    nodes.append(helper.make_node("AveragePool", [src], ["pooled"], kernel_shape=[16, 16], strides=[16, 16]))
    nodes.append(helper.make_node("Conv", ["pooled", "embed_w", "embed_b"], ["image_embeddings"]))


def sam_encoder_nchw(filename):
    nodes, inits = [], []
    sam_embedding_tail(nodes, inits, "input_image")
    graph = helper.make_graph(
        nodes,
        "tiny_sam_encoder",
        [helper.make_tensor_value_info("input_image", TensorProto.FLOAT, [1, 3, SAM_SIDE, SAM_SIDE])],
        [helper.make_tensor_value_info("image_embeddings", TensorProto.FLOAT, [1, 256, 64, 64])],
        initializer=inits,
    )
    save(graph, filename)


def sam_encoder_hwc(filename):
    # samexporter's --use-preprocess graph: (x - mean) / std, HWC -> CHW, zero-pad bottom/right
    # to 1024, add the batch axis. Input: the resized, unpadded image as raw 0-255 floats.
    inits = [
        const("mean", SAM_MEAN),
        const("std", SAM_STD),
        const("side", [SAM_SIDE, SAM_SIDE], np.int64),
        const("zeros4", [0, 0, 0, 0], np.int64),
        const("hw_start", [0], np.int64),
        const("hw_end", [2], np.int64),
        const("axis0", [0], np.int64),
    ]
    nodes = [
        helper.make_node("Sub", ["input_image", "mean"], ["centred"]),
        helper.make_node("Div", ["centred", "std"], ["normalised"]),
        helper.make_node("Transpose", ["normalised"], ["chw"], perm=[2, 0, 1]),
        helper.make_node("Shape", ["input_image"], ["in_shape"]),
        helper.make_node("Slice", ["in_shape", "hw_start", "hw_end"], ["hw"]),
        helper.make_node("Sub", ["side", "hw"], ["pad_hw"]),
        helper.make_node("Concat", ["zeros4", "pad_hw"], ["pads"], axis=0),
        helper.make_node("Pad", ["chw", "pads"], ["padded"], mode="constant"),
        helper.make_node("Unsqueeze", ["padded", "axis0"], ["batched"]),
    ]
    sam_embedding_tail(nodes, inits, "batched")
    graph = helper.make_graph(
        nodes,
        "tiny_sam_encoder_hwc",
        [helper.make_tensor_value_info("input_image", TensorProto.FLOAT, ["image_height", "image_width", 3])],
        [helper.make_tensor_value_info("image_embeddings", TensorProto.FLOAT, [1, 256, 64, 64])],
        initializer=inits,
    )
    save(graph, filename)


def sam_decoder(filename, lowres_four_masks):
    nm = 4 if lowres_four_masks else 3
    radii = ([4.0] if lowres_four_masks else []) + RADII
    iou_base = ([0.99] if lowres_four_masks else []) + IOU_BASE
    # The decoy token 0 of the four-mask model sits 40 low-res pixels to the right of the point.
    shift_x = ([40.0] if lowres_four_masks else []) + [0.0] * 3
    inits = [
        const("grid_x", np.arange(LOWRES, dtype=np.float32).reshape(1, 1, 1, LOWRES)),
        const("grid_y", np.arange(LOWRES, dtype=np.float32).reshape(1, 1, LOWRES, 1)),
        const("r2", np.square(np.array(radii, dtype=np.float32)).reshape(1, nm, 1, 1)),
        const("r_inv", (1.0 / np.array(radii, dtype=np.float32)).reshape(1, nm, 1, 1)),
        const("shift_x", np.array(shift_x, dtype=np.float32).reshape(1, nm, 1, 1)),
        const("iou_base", np.array([iou_base], dtype=np.float32)),
        const("half", [0.5]),
        const("quarter", [0.25]),
        const("zero", [0.0]),
        const("step", [0.05]),
        const("two", [2.0]),
        const("p_start", [0, 0, 0], np.int64),
        const("p_end", [1, 1, 2], np.int64),
        const("vec2", [2], np.int64),
        const("i0", [0], np.int64),
        const("i1", [1], np.int64),
        const("i2", [2], np.int64),
        const("full_side", [1, nm, SAM_SIDE, SAM_SIDE], np.int64),
        const("lead_dims", [1, nm], np.int64),
        const("axes23", [2, 3], np.int64),
        const("zeros2", [0, 0], np.int64),
        const("side_f", [float(SAM_SIDE)]),
    ]
    n = helper.make_node
    nodes = [
        # First point (the prompt), in the 1024 frame; SAM adds 0.5 to reach pixel centres.
        n("Slice", ["point_coords", "p_start", "p_end"], ["p0_3d"]),
        n("Reshape", ["p0_3d", "vec2"], ["p0"]),
        n("Add", ["p0", "half"], ["p0_cont"]),
        n("Mul", ["p0_cont", "quarter"], ["p0_low_cont"]),
        n("Sub", ["p0_low_cont", "half"], ["p0_low"]),
        n("Slice", ["p0_low", "i0", "i1"], ["cx"]),
        n("Slice", ["p0_low", "i1", "i2"], ["cy"]),
        n("Sub", ["grid_x", "cx"], ["dx0"]),
        n("Sub", ["dx0", "shift_x"], ["dx"]),
        n("Sub", ["grid_y", "cy"], ["dy"]),
        n("Mul", ["dx", "dx"], ["dx2"]),
        n("Mul", ["dy", "dy"], ["dy2"]),
        n("Add", ["dx2", "dy2"], ["d2"]),
        n("Sub", ["r2", "d2"], ["inside"]),
        n("Mul", ["inside", "r_inv"], ["disk_logits"]),
        # The other inputs take part (times zero) so no runtime prunes them from the graph.
        n("ReduceMean", ["image_embeddings"], ["emb_mean"], keepdims=0),
        n("ReduceMean", ["mask_input"], ["mask_mean"], keepdims=0),
        n("ReduceMean", ["has_mask_input"], ["has_mask_mean"], keepdims=0),
        n("Add", ["emb_mean", "mask_mean"], ["unused_a"]),
        n("Add", ["unused_a", "has_mask_mean"], ["unused_b"]),
        n("Mul", ["unused_b", "zero"], ["unused_zero"]),
        n("Add", ["disk_logits", "unused_zero"], ["low_res_masks"]),
        # iou_predictions: the base values iff labels sum to 0 and there are exactly 2 points.
        n("ReduceSum", ["point_labels"], ["label_sum"], keepdims=0),
        n("Shape", ["point_labels"], ["labels_shape"]),
        n("Slice", ["labels_shape", "i1", "i2"], ["num_points_i"]),
        n("Cast", ["num_points_i"], ["num_points"], to=TensorProto.FLOAT),
        n("Sub", ["num_points", "two"], ["extra_points"]),
        n("Add", ["label_sum", "extra_points"], ["prompt_off"]),
        n("Mul", ["prompt_off", "step"], ["iou_off"]),
        n("Add", ["iou_base", "iou_off"], ["iou_shifted"]),
        n("Add", ["iou_shifted", "unused_zero"], ["iou_predictions"]),
    ]
    outputs = [
        helper.make_tensor_value_info("masks", TensorProto.FLOAT, [1, nm, "h", "w"]),
        helper.make_tensor_value_info("iou_predictions", TensorProto.FLOAT, [1, nm]),
        helper.make_tensor_value_info("low_res_masks", TensorProto.FLOAT, [1, nm, LOWRES, LOWRES]),
    ]
    if lowres_four_masks:
        nodes.append(n("Identity", ["low_res_masks"], ["masks"]))
    else:
        # The exporter's mask_postprocessing: bilinear (half-pixel) to 1024x1024, crop to the
        # resized image (floor(scale * size + 0.5)), bilinear to orig_im_size.
        nodes += [
            n("Resize", ["low_res_masks", "", "", "full_side"], ["up1024"], mode="linear",
              coordinate_transformation_mode="half_pixel"),
            n("ReduceMax", ["orig_im_size"], ["longest"], keepdims=1),
            n("Div", ["side_f", "longest"], ["scale"]),
            n("Mul", ["orig_im_size", "scale"], ["scaled"]),
            n("Add", ["scaled", "half"], ["scaled_round"]),
            n("Floor", ["scaled_round"], ["prepadded_f"]),
            n("Cast", ["prepadded_f"], ["prepadded"], to=TensorProto.INT64),
            n("Slice", ["up1024", "zeros2", "prepadded", "axes23"], ["cropped"]),
            n("Cast", ["orig_im_size"], ["orig_i"], to=TensorProto.INT64),
            n("Concat", ["lead_dims", "orig_i"], ["out_sizes"], axis=0),
            n("Resize", ["cropped", "", "", "out_sizes"], ["masks"], mode="linear",
              coordinate_transformation_mode="half_pixel"),
        ]
    used = {name for node in nodes for name in node.input}
    inits = [t for t in inits if t.name in used]
    graph = helper.make_graph(
        nodes,
        "tiny_sam_decoder",
        [
            helper.make_tensor_value_info("image_embeddings", TensorProto.FLOAT, [1, 256, 64, 64]),
            helper.make_tensor_value_info("point_coords", TensorProto.FLOAT, [1, "num_points", 2]),
            helper.make_tensor_value_info("point_labels", TensorProto.FLOAT, [1, "num_points"]),
            helper.make_tensor_value_info("mask_input", TensorProto.FLOAT, [1, 1, LOWRES, LOWRES]),
            helper.make_tensor_value_info("has_mask_input", TensorProto.FLOAT, [1]),
            helper.make_tensor_value_info("orig_im_size", TensorProto.FLOAT, [2]),
        ],
        outputs,
        initializer=inits,
    )
    save(graph, filename)


def main():
    os.makedirs(OUT_DIR, exist_ok=True)
    dinov2("tiny_dinov2.onnx", registers=4, static=True)
    dinov2("tiny_dinov2_dynamic.onnx", registers=0, static=False)
    sam_encoder_nchw("tiny_sam_encoder.onnx")
    sam_encoder_hwc("tiny_sam_encoder_hwc.onnx")
    sam_decoder("tiny_sam_decoder.onnx", lowres_four_masks=False)
    sam_decoder("tiny_sam_decoder_lowres.onnx", lowres_four_masks=True)


if __name__ == "__main__":
    main()
