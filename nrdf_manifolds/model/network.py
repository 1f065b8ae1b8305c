r"""How :class:`~nrdf_manifolds.model.NRDF` evaluates: its weights folded into the form a call
uses, the forward pass, and that pass's gradient to the poses written out by hand.

A projection, IK and fitting call the network thousands of times on a few poses each, where the
cost of a call is its number of tensor operations (each has a fixed dispatch cost), not their
arithmetic. Three things keep that number small:

1. **Folded first layer.** The re-centring :math:`q'_j = \bar r_j \otimes q_j` is linear in
   :math:`q_j`, the features :math:`\phi(q'_j)` (:func:`~nrdf_manifolds.math.outer_features`)
   are linear in the entries of :math:`q_j q_j^\top`, and the standardisation
   :math:`(\phi - \mu_j)/\sigma_j` is affine; so the first encoder layer's feature part is
   :math:`\mathrm{vec}(q_j q_j^\top - M_j)^\top A_j` with :math:`A_j` (16 x H) and the symmetric
   :math:`M_j` (whose features are :math:`\mu_j`) computed once from the weights and buffers
   (:func:`fold`). :math:`A_j` is found by polarising
   :func:`~nrdf_manifolds.math.outer_features` itself, so the feature formula stays in one place.
   The mean is subtracted before the product, not folded into the bias: folded, the two large
   terms (the features are magnified up to 100 times) cancel in float32 and lose about four
   digits of the codes.
2. **Depth order.** The joints are taken level by level of the kinematic tree
   (:func:`level_plan`), so each level is one batched matmul per layer (``baddbmm``), the
   feature part of every joint's first layer one matmul for all joints, and the decoder's first
   layer takes the codes in that order (its columns permuted in :func:`fold`).
3. **Input gradient by hand.** With the weights frozen (a projection freezes them), autograd
   would record about 65 nodes per call and replay them; :class:`FrozenField` runs the forward
   pass without recording and :func:`input_gradient` back-propagates it in about 50 operations.
   Under ``create_graph`` (a second derivative) it differentiates the recorded pass instead.

Training (weights requiring grad) runs the same :func:`distances` under autograd, with
:func:`fold` recorded, so the gradients reach the stored weights.
"""

from __future__ import annotations

from typing import Any, List, NamedTuple, Optional, Sequence, Tuple, Union

import torch
from torch.nn import functional as F

from ..math.quaternion import outer_features, qconj, qmul

__all__ = [
    "Folded",
    "FrozenField",
    "Inputs",
    "Plan",
    "decode",
    "distances",
    "encode",
    "fold",
    "fold_inputs",
    "input_gradient",
    "level_plan",
]

#: A parent's rows within the level above: ``None`` (roots), a ``slice`` or an index tensor.
ParentRows = Union[None, slice, torch.Tensor]


class Plan(NamedTuple):
    """How the encoder walks the tree (:func:`level_plan`)."""

    order: torch.Tensor  #: (K,) the joints level by level
    inverse: torch.Tensor  #: (K,) back to the joints' order
    sizes: Tuple[int, ...]  #: joints per level
    parent_rows: Tuple[ParentRows, ...]  #: per level, its joints' parents' rows in the level above


def depth_levels(parents: Sequence[int]) -> List[List[int]]:
    """The joints of each depth of the forest ``parents`` (``-1``: a root; parents precede children)."""
    depth: List[int] = []
    for p in parents:
        depth.append(0 if p < 0 else depth[p] + 1)
    return [[j for j, d in enumerate(depth) if d == level] for level in range(max(depth) + 1)]


def level_plan(parents: Sequence[int]) -> Plan:
    """The :class:`Plan` of a forest: a parent's rows are a ``slice`` where they are consecutive
    (a view, no gather; the common case along limbs), else an index tensor."""
    levels = depth_levels(parents)
    order = [j for level in levels for j in level]
    inverse = [0] * len(order)
    for i, j in enumerate(order):
        inverse[j] = i
    parent_rows: List[ParentRows] = [None]
    for depth in range(1, len(levels)):
        previous = levels[depth - 1]
        rows = [previous.index(parents[j]) for j in levels[depth]]
        consecutive = rows == list(range(rows[0], rows[0] + len(rows)))
        parent_rows.append(slice(rows[0], rows[0] + len(rows)) if consecutive else torch.tensor(rows, dtype=torch.long))
    return Plan(torch.tensor(order), torch.tensor(inverse), tuple(len(level) for level in levels), tuple(parent_rows))


class Folded(NamedTuple):
    """The network's weights in the form :func:`distances` uses (module docstring), depth order,
    with the :class:`Plan` on their device."""

    plan: Plan
    feature: torch.Tensor  #: (K, 16, H): vec(q q^T - M) -> the first encoder layer, all joints
    mean: torch.Tensor  #: (K, 1, 4, 4): -M, minus the outer product whose features are the mean
    bias1: torch.Tensor  #: (K, 1, H): that layer's bias
    parent: Tuple[Optional[torch.Tensor], ...]  #: per level (n, E, H): the parent code's weights (None: roots)
    gather: Tuple[Optional[torch.Tensor], ...]  #: per level (n_above, n): 0/1, the parents' rows where not a slice
    w2: Tuple[torch.Tensor, ...]  #: per level (n, H, E)
    b2: Tuple[torch.Tensor, ...]  #: per level (n, 1, E)
    #: the backward's ``2 feature^T (K, H, 16)`` and per level ``parent^T (n, H, E)`` and ``w2^T (n, E, H)``,
    #: contiguous (detached: :func:`input_gradient` runs with frozen weights; ``None`` while
    #: training records the fold). The decoder's backward reads its weights as they are:
    #: transposed copies would double what a call reads.
    transposed: Optional[Tuple[torch.Tensor, Tuple[Optional[torch.Tensor], ...], Tuple[torch.Tensor, ...]]]
    #: (weight, bias) per Linear: the first's columns in depth order, the last's times output_scale
    decoder: Tuple[Tuple[torch.Tensor, torch.Tensor], ...]
    beta: float  #: the output Softplus's sharpness over output_scale


def feature_map(left: torch.Tensor) -> torch.Tensor:
    r"""``(..., 16, 10)``: the linear map from :math:`\mathrm{vec}(q q^\top)` to
    :math:`\phi(q L)` for right-multiplication matrices ``left (..., 4, 4)`` (so that
    ``outer_features(q @ left) = vec(q q^T) @ feature_map(left)``), by polarisation of the
    quadratic form: :math:`B(e_c, e_d) = (\phi((e_c + e_d)L) - \phi(e_c L) - \phi(e_d L))/2`."""
    single = outer_features(left)  # (..., 4, 10): phi(e_c L), row c of L being e_c L
    pairs = outer_features(left.unsqueeze(-2) + left.unsqueeze(-3))  # (..., 4, 4, 10)
    form = (pairs - single.unsqueeze(-2) - single.unsqueeze(-3)) / 2
    return form.flatten(-3, -2)


class Inputs(NamedTuple):
    """What :func:`fold` takes from the buffers alone (:func:`fold_inputs`), depth order: kept
    while only the weights change (every training step)."""

    plan: Plan  #: on the buffers' device
    features: torch.Tensor  #: (K, 16, 10): :func:`feature_map` of each joint's re-centring
    centre: torch.Tensor  #: (K, 1, 4, 4): -M, minus the outer product whose features are the mean
    inverse_scale: torch.Tensor  #: (K, 10, 1): one over the feature standardisation
    gather: Tuple[Optional[torch.Tensor], ...]  #: per level (n_above, n): 0/1, the parents' rows where not a slice


def fold_inputs(plan: Plan, buffers: Tuple[torch.Tensor, torch.Tensor, torch.Tensor], dtype: torch.dtype) -> Inputs:
    """The :class:`Inputs` of an :class:`~nrdf_manifolds.model.NRDF`'s ``(reference (K, 4),
    feature_mean (K, 10), feature_scale (K, 10))``, in ``dtype`` (computed in float64)."""
    device = buffers[0].device
    order = plan.order.to(device)
    plan = Plan(
        order,
        plan.inverse.to(device),
        plan.sizes,
        tuple(r if r is None or isinstance(r, slice) else r.to(device) for r in plan.parent_rows),
    )
    reference, mean, std = (b.detach().double().index_select(0, order) for b in buffers)
    # q' = q @ left, row c of left being conj(r) (x) e_c
    left = qmul(qconj(reference)[:, None, :], torch.eye(4, dtype=torch.float64, device=device)[None])
    features = feature_map(left)
    # the minimum-norm solution of vec(M) @ features = mean is symmetric, as the columns are
    centre = -(mean.unsqueeze(1) @ torch.linalg.pinv(features)).unflatten(-1, (4, 4))
    sizes = plan.sizes
    gather: List[Optional[torch.Tensor]] = [None]
    for level in range(1, len(sizes)):
        rows = plan.parent_rows[level]
        if isinstance(rows, torch.Tensor):  # a dense 0/1 matrix: the backward's scatter is one matmul
            select = torch.zeros(sizes[level - 1], sizes[level], dtype=dtype, device=device)
            select[rows, torch.arange(sizes[level], device=device)] = 1
            gather.append(select)
        else:
            gather.append(None)
    return Inputs(plan, features.to(dtype), centre.to(dtype), (1 / std).unsqueeze(-1).to(dtype), tuple(gather))


def fold(
    inputs: Inputs,
    enc: Tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor],
    decoder: Sequence[Tuple[torch.Tensor, torch.Tensor]],
    scale: float,
    beta: float,
    frozen: bool,
) -> Folded:
    r"""The :class:`Folded` weights of an :class:`~nrdf_manifolds.model.NRDF`: ``inputs`` from
    its buffers (:func:`fold_inputs`), ``enc`` its ``(enc_w1 (K, 10+E, H), enc_b1 (K, H), enc_w2
    (K, H, E), enc_b2 (K, E))``, ``decoder`` its Linears' ``(weight, bias)``, ``scale`` and
    ``beta`` its output's (:math:`s\,\mathrm{softplus}_\beta(z) = \mathrm{softplus}_{\beta/s}(s z)`,
    so the scale goes into the last Linear). Differentiable in the weights (training records it);
    ``frozen``: also the transposed copies :func:`input_gradient` needs (``None`` otherwise)."""
    plan = inputs.plan
    order = plan.order
    w1, b1, w2, b2 = (t.index_select(0, order) for t in enc)
    feature = inputs.features @ (w1[:, :10] * inputs.inverse_scale)  # rows of the feature weights over their scales
    sizes = list(plan.sizes)
    parent = (None,) + tuple(w1[:, 10:].split(sizes)[1:])
    (first_w, first_b), *middle, (last_w, last_b) = decoder
    K, E = w2.shape[0], w2.shape[2]
    first_w = first_w.reshape(first_w.shape[0], K, E).index_select(1, order).flatten(1)
    layers = ((first_w, first_b), *middle, (scale * last_w, scale * last_b))  # at least one hidden layer (NRDFConfig)
    w2s = w2.split(sizes)
    transposed = None
    if frozen:
        with torch.no_grad():
            transposed = (
                (2 * feature).transpose(1, 2).contiguous(),  # 2: d vec(q q^T)/dq = 2 G q (input_gradient)
                tuple(None if p is None else p.transpose(1, 2).contiguous() for p in parent),
                tuple(w.transpose(1, 2).contiguous() for w in w2s),
            )
    return Folded(
        plan,
        feature,
        inputs.centre,
        b1.unsqueeze(1),
        parent,
        inputs.gather,
        w2s,
        b2.unsqueeze(1).split(sizes),
        transposed,
        layers,
        beta / scale,
    )


# the ATen kernels autograd's SiLU and Softplus nodes call (no Python binding of their own)
_silu_backward = torch.ops.aten.silu_backward.default
_softplus_backward = torch.ops.aten.softplus_backward.default
# F.silu is a Python wrapper (its inplace branch) around this
_silu = torch._C._nn.silu


def encode(w: Folded, q: torch.Tensor, saved: Optional[List[torch.Tensor]] = None) -> torch.Tensor:
    r"""Per-joint codes ``(K, N, E)`` in depth order of poses ``q (K, N, 4)`` in depth order:
    :math:`e_j = \mathrm{silu}(\mathrm{silu}([\phi_j, e_{p(j)}] W_{1j} + b_{1j}) W_{2j} + b_{2j})`
    (the module docstring of :mod:`~nrdf_manifolds.model.nrdf`). ``saved`` collects each level's
    two pre-activations for :func:`input_gradient`."""
    outer = torch.addcmul(w.mean, q.unsqueeze(-1), q.unsqueeze(-2)).flatten(-2)  # (K, N, 16): vec(q q^T - M)
    pre = torch.baddbmm(w.bias1, outer, w.feature).split(list(w.plan.sizes))
    codes: List[torch.Tensor] = []
    for level, rows in enumerate(w.plan.parent_rows):
        if rows is None:
            pre1 = pre[level]
        else:
            parent = codes[-1][rows] if isinstance(rows, slice) else codes[-1].index_select(0, rows)
            weight = w.parent[level]
            assert weight is not None  # every level below the roots has parents
            pre1 = torch.baddbmm(pre[level], parent, weight)
        pre2 = torch.baddbmm(w.b2[level], _silu(pre1), w.w2[level])
        codes.append(_silu(pre2))
        if saved is not None:
            saved += (pre1, pre2)
    return torch.cat(codes)


def decode(w: Folded, codes: torch.Tensor, saved: Optional[List[torch.Tensor]] = None) -> torch.Tensor:
    r"""Distances ``(N,)`` from depth-order codes ``(K, N, E)``: ``softplus_beta(MLP(z))``
    (the decoder's Linear, SiLU, ..., Linear; the output scale folded in). ``saved`` collects
    every Linear's output."""
    z = codes.transpose(0, 1).flatten(1)
    for weight, bias in w.decoder[:-1]:
        z = F.linear(z, weight, bias)
        if saved is not None:
            saved.append(z)
        z = _silu(z)
    z = F.linear(z, *w.decoder[-1])
    if saved is not None:
        saved.append(z)
    return F.softplus(z, beta=w.beta).squeeze(-1)


def distances(w: Folded, poses: torch.Tensor, saved: Optional[List[torch.Tensor]] = None) -> torch.Tensor:
    """Distances ``(N,)`` of poses ``(N, K, 4)`` in the weights' dtype (``saved``: the
    depth-order poses, then :func:`encode`'s and :func:`decode`'s saved tensors)."""
    q = poses.transpose(0, 1).index_select(0, w.plan.order)
    if saved is not None:
        saved.append(q)
    return decode(w, encode(w, q, saved), saved)


def input_gradient(w: Folded, saved: Sequence[torch.Tensor], grad: torch.Tensor) -> torch.Tensor:
    """``(N, K, 4)``: the gradient to the poses of ``grad (N,)`` times the distances that
    :func:`distances` returned with ``saved``: the same pass back-propagated by hand."""
    plan = w.plan
    levels = len(plan.sizes)
    q, enc, dec = saved[0], saved[1 : 1 + 2 * levels], saved[1 + 2 * levels :]
    assert w.transposed is not None, "input_gradient needs weights folded frozen"
    feature_t, parent_t, w2_t = w.transposed
    g = _softplus_backward(grad.unsqueeze(-1), dec[-1], w.beta, 20.0)  # F.softplus's threshold
    last = w.decoder[-1][0]
    g = torch.mm(g, last) if last.shape[0] > 1 else g * last  # an (N, 1) @ (1, H) matmul is a slow kernel
    for i in range(len(w.decoder) - 2, -1, -1):
        g = torch.mm(_silu_backward(g, dec[i]), w.decoder[i][0])
    K, N = q.shape[0], q.shape[1]
    g_codes = g.reshape(N, K, w.w2[0].shape[-1]).transpose(0, 1).contiguous().split(list(plan.sizes))
    g_pre1: List[torch.Tensor] = [g] * levels
    for level in range(levels - 1, -1, -1):
        pre1, pre2 = enc[2 * level], enc[2 * level + 1]
        g_h = torch.bmm(_silu_backward(g_codes[level], pre2), w2_t[level])
        g_pre1[level] = _silu_backward(g_h, pre1)
        rows, parent_w = plan.parent_rows[level], parent_t[level]
        if rows is None or parent_w is None:
            continue
        if isinstance(rows, slice):
            g_codes[level - 1][rows].baddbmm_(g_pre1[level], parent_w)
        else:  # several children per parent: sum their parts by the 0/1 matrix
            part = torch.bmm(g_pre1[level], parent_w)
            above = g_codes[level - 1]
            above.view(above.shape[0], -1).addmm_(w.gather[level], part.view(part.shape[0], -1))
    g_outer = torch.bmm(torch.cat(g_pre1), feature_t)  # (K, N, 16), times 2
    # d vec(q q^T)/dq = (G + G^T) q = 2 G q, G the 4 x 4 gradient of q q^T (symmetric, as A is)
    g_q = torch.bmm(g_outer.view(K * N, 4, 4), q.reshape(K * N, 4, 1)).view(K, N, 4)
    return g_q.index_select(0, plan.inverse).transpose(0, 1)


class FrozenField(torch.autograd.Function):
    """:func:`distances` with frozen weights as one autograd node whose backward is
    :func:`input_gradient` (module docstring, 3). ``apply(poses (N, K, 4), folded)``."""

    @staticmethod
    def forward(ctx: Any, poses: torch.Tensor, w: Folded) -> torch.Tensor:  # type: ignore[override]
        saved: List[torch.Tensor] = []
        out = distances(w, poses, saved)
        ctx.folded, ctx.activations = w, saved
        ctx.save_for_backward(poses)
        return out

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> Tuple[Optional[torch.Tensor], None]:  # type: ignore[override]
        if torch.is_grad_enabled():  # create_graph: a second derivative needs the recorded pass
            (poses,) = ctx.saved_tensors
            (g,) = torch.autograd.grad(distances(ctx.folded, poses), poses, grad, create_graph=True)
            return g, None
        return input_gradient(ctx.folded, ctx.activations, grad), None
