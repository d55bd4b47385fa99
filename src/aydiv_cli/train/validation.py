"""Validation of the training engine: every `train.val.every` epochs and after the last, the
preset's eval split is predicted (each process its share) and scored with the preset's
metric (the `val` record: its summary and per-class figures, `metrics.per_class`); the best
value of `train.val.metric` (default: the headline) keeps best.pt.
"""

from __future__ import annotations

from aydiv_cli import evaluate as M
from aydiv_cli.metrics.per_class import per_class
from aydiv_cli.predict import predict_cache
from aydiv_cli.predictions import merge_tables


class Validation:
    """Mixin of `engine.Trainer`: training-time validation."""

    def _validate(self) -> bool:
        """Validate the current weights; False when interrupted (validation stays pending)."""
        ctx, cache = self.ctx, self.val_cache
        idx = list(range(ctx.rank, len(cache), ctx.world))
        with self.out.progress(f"validate epoch {self.epoch}", len(cache), "frames") as bar:
            res = predict_cache(
                self.module, cache, self.val_builder, self.classes, self.device,
                self.cfg.val.batch_size, self.opts.workers, idx, self.cfg.amp,
                on_batch=lambda n: bar.advance(n * ctx.world),
                should_stop=lambda: self.stop.requested is not None,
            )  # fmt: skip
        if ctx.any_flag(self.stop.requested is not None):
            return False
        tables = ctx.gather_objects(res.table)
        record = None
        if ctx.is_main:
            result = M.evaluate_cache(self.loaded, cache, merge_tables(tables))
            name = self.cfg.val.metric or result.headline[0]
            value = float(result.value(name))
            improved = self.best is None or value > self.best["value"]
            if improved:
                self.best = {"name": name, "value": value, "epoch": self.epoch}
            record = {
                "epoch": self.epoch,
                "name": name,
                "value": value,
                "metric": result.metric,
                "summary": result.summary,
                "per_class": per_class(result),
                "improved": improved,
            }
            self.last_val = {k: record[k] for k in ("epoch", "name", "value", "summary")}
            fps = round(res.frames_per_s * ctx.world, 3)
            self.log.write(
                "val", global_step=self.global_step, best=self.best, frames_per_s=fps, **record
            )
            if not self.opts.json_mode:
                mark = " (best)" if improved else ""
                self.out.info(f"  val epoch {self.epoch}: {name} = {value:.4f}{mark}")
        record = ctx.broadcast_object(record)
        self.val_pending = False
        if record["improved"]:
            self._save(best=True)
        return True
