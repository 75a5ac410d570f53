"""The price table (package data, overridable from a file) and the cost of one call."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from agrivln.models._errors import ModelConfigError

_DATE_SUFFIX = re.compile(r"-\d{4}-\d{2}-\d{2}$")


@dataclass(frozen=True, slots=True)
class Price:
    """Prices of one model in USD per million tokens."""

    input_per_mtok: float
    output_per_mtok: float
    cached_input_per_mtok: float | None = None
    """``None``: cached prompt tokens cost the full input price."""


@dataclass(frozen=True, slots=True)
class PriceTable:
    """Model prices and the date they were taken from their public pages."""

    prices: dict[str, Price]
    as_of: str = ""
    source: str = ""

    def lookup(self, kind: str, model: str, *, official: bool = True) -> Price | None:
        """The price of ``model`` served through prefix ``kind``, or ``None`` when unknown.

        Bare model ids apply to the ``openai`` prefix at OpenAI's own API only
        (``official``): a local or other compatible server answering as ``gpt-4o`` is not
        billed by OpenAI, so it gets a price only from an explicit ``"openai:<model>"`` key
        (a price file). Other prefixes need a ``"<kind>:<model>"`` key. A trailing date
        (``gpt-4.1-mini-2025-04-14``) falls back to the undated id.

        Args:
            kind: The spec prefix.
            model: The model id.
            official: Whether an ``openai`` model is served by api.openai.com.
        """
        for name in (model, _DATE_SUFFIX.sub("", model)):
            keys = [f"{kind}:{name}"]
            if kind == "openai" and official:
                keys.insert(0, name)
            for key in keys:
                if key in self.prices:
                    return self.prices[key]
        return None

    def cost_usd(
        self,
        kind: str,
        model: str,
        input_tokens: int,
        output_tokens: int,
        cached_tokens: int = 0,
        *,
        official: bool = True,
    ) -> float | None:
        """Cost of one call, or ``None`` when the model has no known price (never guessed).

        ``official`` is as in [`lookup`][].
        """
        price = self.lookup(kind, model, official=official)
        if price is None:
            return None
        cached = min(max(cached_tokens, 0), input_tokens)
        cached_rate = (
            price.input_per_mtok
            if price.cached_input_per_mtok is None
            else price.cached_input_per_mtok
        )
        total = (
            (input_tokens - cached) * price.input_per_mtok
            + cached * cached_rate
            + output_tokens * price.output_per_mtok
        )
        return round(total / 1_000_000, 10)


def _parse(data: dict, where: str) -> tuple[dict[str, Price], str, str]:
    models = data.get("models", data)
    if not isinstance(models, dict):
        raise ModelConfigError(f"{where}: 'models' must be an object of model id -> prices")
    out: dict[str, Price] = {}
    for name, entry in models.items():
        if not isinstance(entry, dict) or "input" not in entry or "output" not in entry:
            raise ModelConfigError(
                f"{where}: model {name!r} needs 'input' and 'output' prices (USD per 1M tokens)"
            )
        try:
            out[str(name)] = Price(
                input_per_mtok=float(entry["input"]),
                output_per_mtok=float(entry["output"]),
                cached_input_per_mtok=(
                    None if entry.get("cached_input") is None else float(entry["cached_input"])
                ),
            )
        except (TypeError, ValueError) as exc:
            raise ModelConfigError(
                f"{where}: model {name!r} has a non-numeric price: {exc}"
            ) from exc
    return out, str(data.get("as_of", "")), str(data.get("source", ""))


def builtin_price_table() -> PriceTable:
    """The table shipped with agrivln (``agrivln/models/data/prices.json``)."""
    text = resources.files("agrivln.models").joinpath("data/prices.json").read_text("utf-8")
    prices, as_of, source = _parse(json.loads(text), "built-in prices.json")
    return PriceTable(prices, as_of, source)


def load_price_table(price_file: Path | str | None = None) -> PriceTable:
    """The built-in table, with the entries of ``price_file`` (same JSON layout) over it.

    Raises:
        ModelConfigError: The file is missing or not a valid price table.
    """
    table = builtin_price_table()
    if price_file is None:
        return table
    path = Path(price_file)
    try:
        data = json.loads(path.read_text("utf-8"))
    except OSError as exc:
        raise ModelConfigError(f"price file {path}: cannot read it ({exc})") from exc
    except json.JSONDecodeError as exc:
        raise ModelConfigError(f"price file {path}: invalid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise ModelConfigError(f"price file {path}: expected a JSON object")
    extra, as_of, source = _parse(data, f"price file {path}")
    return PriceTable({**table.prices, **extra}, as_of or table.as_of, source or table.source)


__all__ = ["Price", "PriceTable", "builtin_price_table", "load_price_table"]
