"""``python -m psvh.ablations [overrides]`` (``make ablations``): the paper's Table 1–3 from one declared sweep.

The jobs are config (``conf/sweep/``):

1. ``+sweep=ablations``: one Hydra multirun of ``+stage=finetune`` over every ``conf/ablation/*.yaml``
   (``hydra.sweeper.params: {ablation: glob(*)}``; ``coarse`` trains once, ``refine`` once per R-Net input —
   stage checkpoints are keyed by their config);
2. one run per ``conf/sweep/eval/*.yaml``, each an evaluation of the full model that reuses its stages:
   ``table2_images`` (Table 2, natural-image backgrounds) and ``sim_to_real`` (the real R2N2 models of
   ``../shared/data/r2n2_real`` through ``test_data``; skipped when that tree is absent);
3. tables (markdown + csv) with the paper's numbers beside ours, and Fig. 5 / Fig. 8-style plots, into
   ``outputs/ablations/<time>/`` with ``outputs/ablations/latest`` pointing at it.

Each run folder's ``config.yaml`` (the resolved config ``run_pipeline`` writes) names its role in
``sweep_job`` (``ablation``, or the evaluation's name); :func:`collect` finds the jobs by it, never by folder
names. The ablations and the evaluations are two Hydra launches, not one: the basic sweeper runs the product of
its parameters, and five ablations plus two evaluations of one of them is not a product.

Columns are the categories the runs' ``metrics.json`` list (``protocol.categories``, i.e. ``data.categories``
in its order; the default config's is the paper's: car, airplane, chair, couch). Every "Mean" cell is the mean
of the per-category means (the paper's); each table's footnote gives the per-sample mean (Pix2Vox's "overall")
too, and the csv has both (``mean``, ``sample_mean``).

Extra arguments are Hydra overrides passed to every run, e.g. ``experiment=smoke`` or ``seed=1``; one more,
``seeds=[0,1,2]``, is the driver's: one whole sweep per seed into ``seed<s>/`` (each its own data and
initialisation), then ``table1_seeds.md`` / ``.csv`` beside them with every Table 1 cell and margin as
mean ± std over the seeds (:mod:`~psvh.ablations.seeds`; ``python -m psvh.ablations.join_seeds SWEEP_DIR...
--out DIR`` makes the same table from sweeps run apart).

One job per module: :mod:`~psvh.ablations.driver` launches the runs (:func:`main`), :mod:`~psvh.ablations.tables`
finds the jobs (:func:`collect`) and writes the tables beside the paper's numbers, :mod:`~psvh.ablations.figures`
draws the plots, :mod:`~psvh.ablations.seeds` the table over seeds; this package re-exports their names.
"""

from psvh.ablations.driver import (DECLARED, REAL_R2N2, evaluation_names, evaluation_overrides, main, parse_seeds,
                                   point_latest, real_categories, run_sweep)
from psvh.ablations.figures import figures
from psvh.ablations.seeds import MARGINS, margin_cells, seed_cells, seeds_table, summarise, unsettled
from psvh.ablations.tables import (BASELINE_ROWS, MEAN_NOTE, PAPER_COLUMNS, PAPER_TABLE1, PAPER_TABLE2, PAPER_TABLE3,
                                   ROW_SOURCE, Row, Sweep, categories_of, collect, table1_rows, table_specs, tables,
                                   write_table)
from psvh.compose import CONF_DIR

__all__ = ["BASELINE_ROWS", "CONF_DIR", "DECLARED", "MARGINS", "MEAN_NOTE", "PAPER_COLUMNS", "PAPER_TABLE1",
           "PAPER_TABLE2", "PAPER_TABLE3", "REAL_R2N2", "ROW_SOURCE", "Row", "Sweep", "categories_of", "collect",
           "evaluation_names", "evaluation_overrides", "figures", "main", "margin_cells", "parse_seeds", "point_latest",
           "real_categories", "run_sweep", "seed_cells", "seeds_table", "summarise", "table1_rows",
           "table_specs", "tables", "unsettled", "write_table"]
