"""--protocol got10k against the got10k package 0.1.3 itself: its experiments score the same toy files.

UAV123 runs through got10k's own ExperimentUAV123 (dataset reader included), OTB through its OTB reader and
ExperimentOTB's report; UAV123@10fps and UAVTrack112, which got10k has no reader for, through ExperimentUAV123's
report over the same annotation files.
"""

import io

import numpy as np
import pytest

from cgtrack_deploy.evaluation.datasets import load_dataset
from cgtrack_deploy.evaluation.scoring import score_folders
from helpers.eval_datasets import TOY_TRACKERS, toy_benchmark

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg", force=True)
got10k_experiments = pytest.importorskip("got10k.experiments")
got10k_datasets = pytest.importorskip("got10k.datasets")


class AnnotationFiles:
    """What got10k's report() iterates: (image files, annotation) pairs, and the sequence names."""

    def __init__(self, files):
        self.seq_names = list(files)
        self.annos = []
        for path in files.values():
            with open(path) as f:  # as got10k's OTB reader reads any separator
                self.annos.append(np.loadtxt(io.StringIO(f.read().replace(",", " "))))

    def __len__(self):
        return len(self.seq_names)

    def __iter__(self):
        return iter([([], anno) for anno in self.annos])


def _experiment(cls, dataset, root):
    experiment = cls.__new__(cls)
    experiment.dataset, experiment.nbins_iou, experiment.nbins_ce = dataset, 21, 51
    experiment.result_dir, experiment.report_dir = str(root / "results"), str(root / "reports")
    return experiment


def _got10k_report(name, root, names):
    if name == "uav123":
        (root / "reports").mkdir()  # got10k wants more than three entries in the dataset folder
        experiment = got10k_experiments.ExperimentUAV123(str(root), result_dir=str(root), report_dir=str(root))
        experiment.result_dir, experiment.report_dir = str(root / "results"), str(root / "reports")
    elif name == "otb100":
        experiment = _experiment(got10k_experiments.ExperimentOTB, got10k_datasets.OTB(str(root), 2015, False), root)
    else:
        anno = {
            "uav123_10fps": lambda n: root / "anno" / "UAV123_10fps" / f"{n}.txt",
            "uavtrack112": lambda n: root / "anno" / f"{n}.txt",
        }[name]
        experiment = _experiment(
            got10k_experiments.ExperimentUAV123, AnnotationFiles({n: anno(n) for n in names}), root
        )
    assert sorted(experiment.dataset.seq_names) == sorted(names)
    return experiment.report(list(TOY_TRACKERS))


@pytest.mark.parametrize("name", ["uav123", "uav123_10fps", "uavtrack112", "otb100"])
def test_got10k_protocol_equals_the_got10k_package(tmp_path, name):
    names = list(toy_benchmark(tmp_path, name))
    dataset = load_dataset(name, tmp_path, names)
    theirs = _got10k_report(name, tmp_path, names)
    ours = score_folders([tmp_path / "results" / t for t in TOY_TRACKERS], dataset, "got10k")
    for score in ours:
        performance = theirs[score.name]
        for i, seq in enumerate(score.curves.names):
            expected = performance["seq_wise"][seq]
            np.testing.assert_allclose(score.curves.success[i], expected["success_curve"], rtol=0, atol=1e-12)
            np.testing.assert_allclose(score.curves.precision[i], expected["precision_curve"], rtol=0, atol=1e-12)
        summary = score.curves.summary()
        assert summary["auc"] == pytest.approx(performance["overall"]["success_score"], abs=1e-12)
        assert summary["p20"] == pytest.approx(performance["overall"]["precision_score"], abs=1e-12)
        assert summary["op50"] == pytest.approx(performance["overall"]["success_rate"], abs=1e-12)
        assert summary["np20"] is None  # got10k defines no normalised precision here
    messy = next(s for s in ours if s.name == "messy")
    assert (messy.issues.non_finite, messy.issues.negative) == (9, 6)  # scored as got10k scores them
