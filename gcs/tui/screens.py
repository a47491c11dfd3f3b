"""Modal dialogs of the console: a yes/no confirmation and the learner-parameter editor."""

from __future__ import annotations

import tomllib
from collections.abc import Awaitable, Callable, Mapping
from typing import Any, ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Grid, Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, Input, Label, Static

__all__ = ["EDITABLE_LEARNER_KEYS", "ConfirmScreen", "EditLearnerScreen", "parse_value"]

EDITABLE_LEARNER_KEYS = (
    "sigma", "eta", "w_e", "w_du", "w_u", "w_v", "w_acc", "u_abs", "du_dt", "d2u_dt2",
)  # fmt: skip
"""The `[learner]` keys the editor offers (`Campaign.set_learner_params` validates them and
keeps the learner's state; the algorithm and the equality toggles stay as configured)."""


class ConfirmScreen(ModalScreen[bool]):
    """A question answered with y (True) or n / Escape (False); No is focused first."""

    BINDINGS: ClassVar = [
        Binding("y", "answer(True)", "Yes"),
        Binding("n,escape", "answer(False)", "No"),
    ]

    def __init__(self, question: str, yes: str = "Yes", no: str = "No", danger: bool = False):
        super().__init__()
        self.question, self.yes, self.no, self.danger = question, yes, no, danger

    def compose(self) -> ComposeResult:
        with Vertical(id="dialog", classes="danger" if self.danger else ""):
            yield Label(self.question, id="question")
            with Horizontal(id="buttons"):
                variant = "error" if self.danger else "primary"
                yield Button(f"{self.yes} (y)", id="yes", variant=variant)
                yield Button(f"{self.no} (n)", id="no", variant="default")

    def on_mount(self) -> None:
        self.query_one("#no", Button).focus()

    def action_answer(self, answer: bool) -> None:
        self.dismiss(answer)

    @on(Button.Pressed)
    def _pressed(self, event: Button.Pressed) -> None:
        self.dismiss(event.button.id == "yes")


def parse_value(text: str) -> Any:
    """A TOML value from an input field (`0.2`, `inf`, `true`); a bare word stays a string."""
    text = text.strip()
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


class EditLearnerScreen(ModalScreen[dict | None]):
    """Edit learner parameters between trials.

    `values` are the current values of `EDITABLE_LEARNER_KEYS`; `apply(changes)` is awaited
    with the changed keys only and must raise (ConfigError / ValueError / CampaignError) when
    the engine refuses them: the message is shown and the dialog stays open. Dismisses with the
    applied changes, or None when cancelled."""

    BINDINGS: ClassVar = [Binding("escape", "cancel", "Cancel")]

    def __init__(
        self,
        values: Mapping[str, Any],
        apply: Callable[[dict[str, Any]], Awaitable[Any]],
    ):
        super().__init__()
        self.values = dict(values)
        self.apply = apply

    def compose(self) -> ComposeResult:
        with Vertical(id="dialog"):
            yield Label("Learner parameters for the next trial", id="question")
            with Grid(id="fields"):
                for key, value in self.values.items():
                    yield Label(key)
                    yield Input(_show(value), id=f"f-{key}")
            yield Static("", id="error")
            with Horizontal(id="buttons"):
                yield Button("Apply (enter)", id="apply", variant="primary")
                yield Button("Cancel (esc)", id="cancel")

    def changes(self) -> dict[str, Any]:
        out = {}
        for key, old in self.values.items():
            text = self.query_one(f"#f-{key}", Input).value
            if text.strip() != _show(old):
                out[key] = parse_value(text)
        return out

    async def _submit(self) -> None:
        changes = self.changes()
        if not changes:
            self.dismiss(None)
            return
        try:
            await self.apply(changes)
        except Exception as exc:  # refused: say why and stay open
            self.query_one("#error", Static).update(f"refused: {exc}")
            return
        self.dismiss(changes)

    @on(Input.Submitted)
    async def _entered(self) -> None:
        await self._submit()

    @on(Button.Pressed, "#apply")
    async def _apply(self) -> None:
        await self._submit()

    @on(Button.Pressed, "#cancel")
    def action_cancel(self) -> None:
        self.dismiss(None)


def _show(value: Any) -> str:
    if isinstance(value, float):
        return "inf" if value == float("inf") else repr(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)
