"""`cgtrack-export --counts`: parameters and MACs of every configuration beside the paper's numbers
(docs/design.md, Counts)."""

from __future__ import annotations

from typing import Iterator

from .paper import HEAD_COUNTS, MODEL_COUNTS


def _build(variant, fusion="concat_se", head="eg", eg_ratio=2):
    """The architecture alone: counting needs no initialisation or calibration of the weights."""
    from cgtrack_deploy.models import CGTrack

    return CGTrack(variant, fusion=fusion, head=head, eg_ratio=eg_ratio).eval()


def _diff(ours, paper) -> str:
    if paper is None:
        return ""
    return "ok" if ours == paper else f"{ours - paper:+,}"


def _n(value) -> str:
    return "" if value is None else f"{value:,}"


def rows(macs: bool = True, variants=None) -> Iterator[str]:
    """Table lines; `variants` limits the whole-model rows (e.g. ["t"]), head rows are always shown."""
    from cgtrack_deploy.models.counts import count_macs, count_params

    yield (
        f"{'configuration':<30}{'paper M':>8}{'visible':>12}{'paper vis.':>12}{'':>4}{'module':>12}"
        f"{'paper mod.':>12}{'':>4}{'FlopCounter GMACs':>18}{'paper thop':>11}"
    )
    for (variant, fusion, head, ratio), ref in MODEL_COUNTS.items():
        if variants is not None and variant not in variants:
            continue
        model = _build(variant, fusion, head, ratio)
        p = count_params(model)
        g = count_macs(model) / 1e9 if macs else float("nan")
        ref_g = ref.get("flop_counter_gmacs")
        name = f"CGTrack-{variant.upper()} {fusion} {head}{ratio}"
        yield (
            f"{name:<30}{ref['paper_m']:>8.3f}{p['visible']:>12,}{ref['visible']:>12,}"
            f"{_diff(p['visible'], ref['visible']):>4}"
            f"{p['module']:>12,}{_n(ref.get('module')):>12}{_diff(p['module'], ref.get('module')):>4}"
            f"{g:>9.4f}{' (' + format(ref_g, '.4f') + ')' if ref_g else '':>9}{ref['paper_gmacs']:>11.3f}"
        )
        del model
    for (head, ratio), ref in HEAD_COUNTS.items():
        model = _build("t", head=head, eg_ratio=ratio)
        p = count_params(model.head)
        name = f"head only: {head} r={ratio}" if head == "eg" else f"head only: {head}"
        yield (
            f"{name:<30}{ref['paper_m']:>8.3f}{p['visible']:>12,}{ref['visible']:>12,}"
            f"{_diff(p['visible'], ref['visible']):>4}"
        )
        del model
    yield (
        "visible = Conv/Linear/BN weights+biases (attention-bias tables excluded); module = sum of "
        "model.parameters(); 'ok' = equal to the paper's table. Paper GMACs come from thop (attention matmuls not "
        "counted), FlopCounterMode counts them, so those columns differ by design."
    )
