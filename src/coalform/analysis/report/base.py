"""What a section of the report is (:class:`Section`), what it gives (:class:`Part`) and what it
reads (:class:`ReportData`: the prepared trials and the tables several sections share, each
computed once, on first use)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import pandas as pd

from coalform.analysis.plots import FigureFiles
from coalform.analysis.report.html import _unique
from coalform.analysis.reproduction import Evaluation, evaluate
from coalform.analysis.stats import statistics
from coalform.analysis.tables import cell_table, success_table
from coalform.analysis.viability import Thresholds, classify, summarize

__all__ = ["Part", "ReportData", "Section"]


@dataclass(frozen=True)
class ReportData:
    """The input of every section: the prepared trials (:func:`coalform.analysis.stats.prepare`),
    the store's metadata, the viability thresholds, the grid's combinations (None: those in
    ``df``), whether to draw figures and the dynamic missions (None: none). The shared tables
    are properties, computed once."""

    df: pd.DataFrame
    meta: Mapping[str, Any]
    th: Thresholds
    combinations: Iterable[tuple[Any, ...]] | None = None
    with_figures: bool = True
    missions: pd.DataFrame | None = None
    """The database's dynamic missions (:func:`coalform.experiments.store.load_missions`)."""

    @property
    def grid(self) -> str:
        """The grid's name (the store's, else the trials', else ``(unnamed)``)."""
        return str(self.meta.get("grid") or (_unique(self.df, "grid") or ["(unnamed)"])[0])

    @cached_property
    def cells(self) -> pd.DataFrame:
        """One row per algorithm and cell (:func:`coalform.analysis.tables.cell_table`)."""
        return cell_table(self.df)

    @cached_property
    def success(self) -> pd.DataFrame:
        """Success rates per algorithm and composition."""
        return success_table(self.df)

    @cached_property
    def tests(self) -> tuple[pd.DataFrame, pd.DataFrame]:
        """The omnibus and the pairwise tests (:func:`coalform.analysis.stats.statistics`)."""
        return statistics(self.df)

    @cached_property
    def viability_cells(self) -> pd.DataFrame:
        """Verdicts per algorithm, combination and criterion."""
        return classify(self.df, self.th, combinations=self.combinations)

    @cached_property
    def viability_summary(self) -> pd.DataFrame:
        """The viability scores per algorithm and kind of collective."""
        return summarize(self.viability_cells, self.th)

    @cached_property
    def evaluations(self) -> list[Evaluation]:
        """The paper's findings checked on these trials."""
        return evaluate(self.df)


@dataclass(frozen=True)
class Part:
    """What a section gives the report: the variables its partial reads (``context``; every
    name unique across the sections), its tables (name: machine-readable CSV form, display form
    for Markdown, the Markdown formatters) and its figures, written in that order."""

    context: Mapping[str, Any]
    tables: Mapping[str, tuple[pd.DataFrame, pd.DataFrame, Mapping[str, Any] | None]] = field(
        default_factory=dict
    )
    figures: tuple[FigureFiles, ...] = ()


@dataclass(frozen=True)
class Section:
    """One section of the page: its anchor and partial ``templates/report/<name>.html.j2``, its
    title in the navigation, and ``build`` (None: the section is left out of this report).
    ``trials``: whether it reads the trials (a report of a database without any, only of
    dynamic missions, has just the sections that do not)."""

    name: str
    title: str
    build: Callable[[ReportData], Part | None]
    trials: bool = True
