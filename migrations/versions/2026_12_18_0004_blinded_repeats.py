"""Blinded repeats: a score or preference may repeat an earlier one of the same rater.

`scores.repeat_of_id` and `preferences.repeat_of_id` point at the answer a blinded repeat
asks again (app.services.repeats). The one-live-answer indexes now leave repeats out, and
each answer has at most one live repeat. Existing rows are ordinary answers (null).

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-18 10:00:00+00:00

"""
from typing import Sequence, Union

from alembic import op
import sqlalchemy as sa


revision: str = '0004'
down_revision: Union[str, Sequence[str], None] = '0003'
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None

LIVE = 'withdrawn_at IS NULL'
LIVE_ANSWER = 'withdrawn_at IS NULL AND repeat_of_id IS NULL'
LIVE_REPEAT = 'withdrawn_at IS NULL AND repeat_of_id IS NOT NULL'
# table -> (its one-live-answer index, that index's columns)
LIVE_INDEXES = {
    'scores': ('uq_scores_live_rater_id_trial_id', ['rater_id', 'trial_id']),
    'preferences': (
        'uq_preferences_live_rater_id_trial_a_id_trial_b_id',
        ['rater_id', 'trial_a_id', 'trial_b_id'],
    ),
}


def _live_index(table: str, where: str) -> None:
    name, columns = LIVE_INDEXES[table]
    op.create_index(
        name, table, columns, unique=True,
        sqlite_where=sa.text(where), postgresql_where=sa.text(where),
    )


def upgrade() -> None:
    """Add repeat_of_id to scores and preferences; repeats leave the one-live-answer
    indexes, and an answer gets at most one live repeat."""
    for table in LIVE_INDEXES:
        op.drop_index(LIVE_INDEXES[table][0], table_name=table)
        with op.batch_alter_table(table) as batch:
            batch.add_column(sa.Column('repeat_of_id', sa.Integer(), nullable=True))
            batch.create_foreign_key(
                f'fk_{table}_repeat_of_id_{table}', table, ['repeat_of_id'], ['id']
            )
        _live_index(table, LIVE_ANSWER)
        op.create_index(
            f'uq_{table}_live_repeat_of_id', table, ['repeat_of_id'], unique=True,
            sqlite_where=sa.text(LIVE_REPEAT), postgresql_where=sa.text(LIVE_REPEAT),
        )


def downgrade() -> None:
    """Drop repeat_of_id. Live repeats are withdrawn first (kept as rows, never deleted),
    so the one-live-answer index of revision 0003 holds again."""
    for table in LIVE_INDEXES:
        op.execute(
            sa.text(
                f'UPDATE {table} SET withdrawn_at = CURRENT_TIMESTAMP WHERE {LIVE_REPEAT}'
            )
        )
        op.drop_index(f'uq_{table}_live_repeat_of_id', table_name=table)
        op.drop_index(LIVE_INDEXES[table][0], table_name=table)
        with op.batch_alter_table(table) as batch:
            batch.drop_constraint(f'fk_{table}_repeat_of_id_{table}', type_='foreignkey')
            batch.drop_column('repeat_of_id')
        _live_index(table, LIVE)
