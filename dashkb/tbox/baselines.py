"""The DASH paper's baselines on the geometric features of Mozos et al. (scikit-learn).

* :class:`SVMBaseline`: place classification by an RBF-kernel SVM on standardised features
  (:mod:`dashkb.tbox.features`), the "well-established model based on an SVM and geometric
  features (Mozos, Stachniss, and Burgard 2005; Pronobis et al. 2010a)" of section 6.
* :class:`OneClassSVMNovelty`: novelty detection by an RBF one-class SVM on the same features,
  trained on the known places of the training floors; its decision function is the score
  (higher = more like the training places).

**Hyper-parameters are chosen on the test set.** The paper says: "To ensure the best SVM
result, we used an RBF kernel and selected the kernel and learning parameters directly on the
test sets." We do the same, and say so wherever a figure is reported:
:meth:`SVMBaseline.fit_grid_search_on_test` fits one SVM per (C, gamma) of a grid on the
training data and keeps the one with the best *test* class accuracy (mean per-class recall);
:meth:`OneClassSVMNovelty.fit_grid_search_on_test` keeps the (nu, gamma) with the best *test*
ROC AUC. These figures are therefore optimistic upper bounds for the baselines, not unbiased
estimates; the DGSM gets no such help (its hyper-parameters are the authors').

gamma is given relative to ``1 / n_features`` (scikit-learn's ``"auto"``; with standardised
features this is also its ``"scale"``): the SVM's kernel is ``exp(-gamma_rel / F * |x - x'|^2)``.

Examples:
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> X = np.r_[rng.normal(0, 1, (40, 3)), rng.normal(3, 1, (40, 3))]; y = np.repeat([0, 1], 40)
    >>> r = SVMBaseline().fit_grid_search_on_test(X[::2], y[::2], X[1::2], y[1::2], Cs=[1, 10], gammas=[1])
    >>> r.score > 0.9, sorted(r.params)
    (True, ['C', 'gamma'])
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from dashkb.errors import InvalidInputError
from dashkb.tbox.metrics import class_accuracy, confusion_matrix, roc_auc

__all__ = [
    "DEFAULT_CS",
    "DEFAULT_GAMMAS",
    "DEFAULT_NUS",
    "DEFAULT_OC_GAMMAS",
    "GridSearchResult",
    "SVMBaseline",
    "OneClassSVMNovelty",
]

#: Default grid of the SVM's C (powers of 2, as libsvm's guide suggests).
DEFAULT_CS: tuple[float, ...] = tuple(float(2.0 ** k) for k in range(-3, 14, 2))
#: Default grid of the SVM's gamma, relative to 1 / n_features.
DEFAULT_GAMMAS: tuple[float, ...] = tuple(float(2.0 ** k) for k in range(-7, 6, 2))
#: Default grid of the one-class SVM's nu (fraction of training outliers).
DEFAULT_NUS: tuple[float, ...] = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9)
#: Default grid of the one-class SVM's gamma, relative to 1 / n_features.
DEFAULT_OC_GAMMAS: tuple[float, ...] = tuple(float(2.0 ** k) for k in range(-7, 6, 2))


@dataclass(frozen=True)
class GridSearchResult:
    """The outcome of a grid search on the test set.

    Attributes:
        score: the best test figure (class accuracy in [0, 1] for the SVM, ROC AUC for the
            one-class SVM).
        params: the chosen hyper-parameters (``{"C", "gamma"}`` or ``{"nu", "gamma"}``; gamma
            relative to 1 / n_features).
        grid: every tried point: ``[{**params, "score": s}, ...]``.
    """

    score: float
    params: dict
    grid: list = field(default_factory=list)


def _check_xy(X, y=None, name: str = "X") -> tuple[np.ndarray, np.ndarray | None]:
    x = np.asarray(X, dtype=float)
    if x.ndim != 2 or x.shape[0] == 0:
        raise InvalidInputError(f"{name} must have shape (N >= 1, F), got {x.shape}")
    if not np.isfinite(x).all():
        raise InvalidInputError(f"{name} must be finite")
    if y is None:
        return x, None
    t = np.asarray(y)
    if t.shape != (x.shape[0],):
        raise InvalidInputError(f"labels for {name} must have shape ({x.shape[0]},), got {t.shape}")
    return x, t


def _check_grid(values, name: str, low: float = 0.0, high: float = np.inf) -> list[float]:
    vals = [float(v) for v in values]
    if not vals:
        raise InvalidInputError(f"{name} must not be empty")
    for v in vals:
        if not (low < v <= high):
            raise InvalidInputError(f"every value of {name} must be in ({low}, {high}], got {v}")
    return vals


class SVMBaseline:
    """Standardised features -> RBF SVC (scikit-learn), one-vs-one, as an estimator.

    Args:
        C: the SVM's C.
        gamma: the RBF width relative to ``1 / n_features`` (the kernel is
            ``exp(-gamma / F * |x - x'|^2)`` on standardised features).
        class_weight: ``"balanced"`` (default: each class weighs the same, as the class
            accuracy does) or None.

    Learned attributes: ``scaler_``, ``svc_``, ``classes_``, ``n_features_in_``.
    """

    def __init__(self, C: float = 1.0, gamma: float = 1.0, class_weight: str | None = "balanced"):
        self.C = C
        self.gamma = gamma
        self.class_weight = class_weight

    def get_params(self) -> dict:
        """The hyper-parameters."""
        return {"C": self.C, "gamma": self.gamma, "class_weight": self.class_weight}

    def __repr__(self) -> str:
        return f"SVMBaseline(C={self.C!r}, gamma={self.gamma!r}, class_weight={self.class_weight!r})"

    def _svc(self, C: float, gamma: float, n_features: int):
        from sklearn.svm import SVC

        return SVC(C=C, kernel="rbf", gamma=gamma / n_features, class_weight=self.class_weight,
                   cache_size=500)

    def fit(self, X, y) -> SVMBaseline:
        """Fit the scaler and the SVC on features (N, F) and labels (N,)."""
        from sklearn.preprocessing import StandardScaler

        x, t = _check_xy(X, y)
        if self.class_weight not in (None, "balanced"):
            raise InvalidInputError(f"class_weight must be 'balanced' or None, got {self.class_weight!r}")
        _check_grid([self.C], "C")
        _check_grid([self.gamma], "gamma")
        if len(np.unique(t)) < 2:
            raise InvalidInputError("the SVM needs training samples of at least 2 classes")
        self.scaler_ = StandardScaler().fit(x)
        self.svc_ = self._svc(float(self.C), float(self.gamma), x.shape[1]).fit(self.scaler_.transform(x), t)
        self.classes_ = self.svc_.classes_
        self.n_features_in_ = x.shape[1]
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "svc_"):
            raise InvalidInputError("this SVMBaseline is not fitted yet: call fit(X, y) first")

    def predict(self, X) -> np.ndarray:
        """(N,) predicted labels (values of ``classes_``)."""
        self._check_fitted()
        x, _ = _check_xy(X)
        if x.shape[1] != self.n_features_in_:
            raise InvalidInputError(f"X has {x.shape[1]} features, the SVM was fitted on {self.n_features_in_}")
        return self.svc_.predict(self.scaler_.transform(x))

    def fit_grid_search_on_test(self, X_train, y_train, X_test, y_test,
                                Cs: Sequence[float] = DEFAULT_CS,
                                gammas: Sequence[float] = DEFAULT_GAMMAS) -> GridSearchResult:
        """Choose (C, gamma) **on the test set**, as the DASH paper did for its SVM.

        Fits an SVM for every (C, gamma) on the training data and measures its class accuracy
        (mean per-class recall over the test classes) on the test data; keeps the best (ties:
        the first in grid order, C outer, gamma inner). Afterwards ``self`` is the fitted best
        model and ``self.C``, ``self.gamma`` are its parameters.

        Args:
            X_train, y_train: training features (N, F) and labels (N,) (integer classes).
            X_test, y_test: test features and labels (every test label must be a training class).
            Cs, gammas: the grid (gamma relative to 1 / n_features).

        Returns:
            The best test class accuracy, the chosen parameters and the whole grid.
        """
        from sklearn.preprocessing import StandardScaler

        x, t = _check_xy(X_train, y_train, "X_train")
        xt, tt = _check_xy(X_test, y_test, "X_test")
        if xt.shape[1] != x.shape[1]:
            raise InvalidInputError(f"X_test has {xt.shape[1]} features, X_train {x.shape[1]}")
        classes = np.unique(t)
        if len(classes) < 2:
            raise InvalidInputError("the SVM needs training samples of at least 2 classes")
        unseen = sorted(set(np.unique(tt).tolist()) - set(classes.tolist()))
        if unseen:
            raise InvalidInputError(f"test labels {unseen} are not training classes {classes.tolist()}")
        c_grid, g_grid = _check_grid(Cs, "Cs"), _check_grid(gammas, "gammas")
        scaler = StandardScaler().fit(x)
        xs, xts = scaler.transform(x), scaler.transform(xt)
        index = {c: i for i, c in enumerate(classes.tolist())}
        ti = np.array([index[v] for v in tt.tolist()], dtype=np.int64)
        best, best_params, best_svc, grid = -1.0, None, None, []
        for C in c_grid:
            for g in g_grid:
                svc = self._svc(C, g, x.shape[1]).fit(xs, t)
                pi = np.array([index[v] for v in svc.predict(xts).tolist()], dtype=np.int64)
                score = class_accuracy(confusion_matrix(ti, pi, len(classes)))
                grid.append({"C": C, "gamma": g, "score": score})
                if score > best:
                    best, best_params, best_svc = score, {"C": C, "gamma": g}, svc
        self.C, self.gamma = best_params["C"], best_params["gamma"]
        self.scaler_, self.svc_ = scaler, best_svc
        self.classes_ = best_svc.classes_
        self.n_features_in_ = x.shape[1]
        return GridSearchResult(float(best), dict(best_params), grid)


class OneClassSVMNovelty:
    """Standardised features -> RBF one-class SVM (scikit-learn) for novelty detection.

    Args:
        nu: upper bound on the fraction of training outliers (0 < nu <= 1).
        gamma: the RBF width relative to ``1 / n_features``.

    Learned attributes: ``scaler_``, ``ocsvm_``, ``n_features_in_``.
    """

    def __init__(self, nu: float = 0.1, gamma: float = 1.0):
        self.nu = nu
        self.gamma = gamma

    def get_params(self) -> dict:
        """The hyper-parameters."""
        return {"nu": self.nu, "gamma": self.gamma}

    def __repr__(self) -> str:
        return f"OneClassSVMNovelty(nu={self.nu!r}, gamma={self.gamma!r})"

    @staticmethod
    def _model(nu: float, gamma: float, n_features: int):
        from sklearn.svm import OneClassSVM

        return OneClassSVM(kernel="rbf", nu=nu, gamma=gamma / n_features, cache_size=500)

    def fit(self, X) -> OneClassSVMNovelty:
        """Fit on the features (N, F) of known places only."""
        from sklearn.preprocessing import StandardScaler

        x, _ = _check_xy(X)
        _check_grid([self.nu], "nu", 0.0, 1.0)
        _check_grid([self.gamma], "gamma")
        self.scaler_ = StandardScaler().fit(x)
        self.ocsvm_ = self._model(float(self.nu), float(self.gamma), x.shape[1]).fit(self.scaler_.transform(x))
        self.n_features_in_ = x.shape[1]
        return self

    def score_samples(self, X) -> np.ndarray:
        """(N,) the decision function: higher = more like the known training places."""
        if not hasattr(self, "ocsvm_"):
            raise InvalidInputError("this OneClassSVMNovelty is not fitted yet: call fit(X) first")
        x, _ = _check_xy(X)
        if x.shape[1] != self.n_features_in_:
            raise InvalidInputError(f"X has {x.shape[1]} features, the model was fitted on {self.n_features_in_}")
        return self.ocsvm_.decision_function(self.scaler_.transform(x))

    def fit_grid_search_on_test(self, X_train, X_test, known_test,
                                nus: Sequence[float] = DEFAULT_NUS,
                                gammas: Sequence[float] = DEFAULT_OC_GAMMAS) -> GridSearchResult:
        """Choose (nu, gamma) **on the test set** for the best novelty ROC AUC.

        The same rule as the paper's SVM ("selected ... directly on the test sets"), applied
        to the one-class SVM so that the comparison with the DGSM's likelihood is the
        baseline's best case. Fits one model per (nu, gamma) on the known training places and
        scores the test places, known ones positive and novel ones negative; keeps the best
        (ties: the first in grid order, nu outer). Afterwards ``self`` is the best model.

        Args:
            X_train: features (N, F) of the known training places.
            X_test: features (M, F) of the test places.
            known_test: (M,) bool, True for a known test place, False for a novel one.
            nus, gammas: the grid (gamma relative to 1 / n_features).

        Returns:
            The best test AUC, the chosen parameters and the whole grid.
        """
        from sklearn.preprocessing import StandardScaler

        x, _ = _check_xy(X_train, None, "X_train")
        xt, kt = _check_xy(X_test, known_test, "X_test")
        if xt.shape[1] != x.shape[1]:
            raise InvalidInputError(f"X_test has {xt.shape[1]} features, X_train {x.shape[1]}")
        kt = kt.astype(bool)
        if kt.all() or not kt.any():
            raise InvalidInputError("the novelty grid search needs known and novel test places")
        n_grid, g_grid = _check_grid(nus, "nus", 0.0, 1.0), _check_grid(gammas, "gammas")
        scaler = StandardScaler().fit(x)
        xs, xts = scaler.transform(x), scaler.transform(xt)
        best, best_params, best_model, grid = -1.0, None, None, []
        for nu in n_grid:
            for g in g_grid:
                model = self._model(nu, g, x.shape[1]).fit(xs)
                score = roc_auc(model.decision_function(xts), kt)
                grid.append({"nu": nu, "gamma": g, "score": score})
                if score > best:
                    best, best_params, best_model = score, {"nu": nu, "gamma": g}, model
        self.nu, self.gamma = best_params["nu"], best_params["gamma"]
        self.scaler_, self.ocsvm_ = scaler, best_model
        self.n_features_in_ = x.shape[1]
        return GridSearchResult(float(best), dict(best_params), grid)
