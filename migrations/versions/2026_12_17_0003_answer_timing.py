"""Keep how long after serving each answer arrived, and how long its replay takes to watch.

`submissions.served_to_answer_s`: seconds from the item's first serving to the rater to
the answer's arrival (null when it was not served to that rater). `submissions.watch_s`:
seconds the item's replay takes to play through release + 0.3 s at normal speed. Rows of
earlier revisions keep nulls: their timing was never measured.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-17 06:00:00+00:00

"""
from typing import Sequence, Union

from alembic import op
import sqlalchemy as sa


revision: str = '0003'
down_revision: Union[str, Sequence[str], None] = '0002'
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    """Add the two nullable timing columns to submissions."""
    with op.batch_alter_table('submissions') as batch:
        batch.add_column(sa.Column('served_to_answer_s', sa.Float(), nullable=True))
        batch.add_column(sa.Column('watch_s', sa.Float(), nullable=True))


def downgrade() -> None:
    """Drop the timing columns (the answers themselves are kept)."""
    with op.batch_alter_table('submissions') as batch:
        batch.drop_column('watch_s')
        batch.drop_column('served_to_answer_s')
