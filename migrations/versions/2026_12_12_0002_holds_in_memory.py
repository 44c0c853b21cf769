"""Drop the holds table: items held for raters now live in the server's memory.

Choosing a rater's next item wrote a hold row, so every /next waited for the database's
write lock, which an answer's fsynced commit holds for as long as the disk takes. Holds
are short-lived (minutes) and matter only while the server runs (app.services.holds).

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-12 16:05:00+00:00

"""
from typing import Sequence, Union

from alembic import op
import sqlalchemy as sa


revision: str = '0002'
down_revision: Union[str, Sequence[str], None] = '0001'
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    """Drop the holds table (its rows expire within minutes; none is worth keeping)."""
    op.drop_index(op.f('ix_holds_session_id_expires_at'), table_name='holds')
    op.drop_index(op.f('ix_holds_rater_id'), table_name='holds')
    op.drop_table('holds')


def downgrade() -> None:
    """Recreate the holds table of revision 0001, empty."""
    op.create_table('holds',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('session_id', sa.Integer(), nullable=False),
    sa.Column('rater_id', sa.Integer(), nullable=False),
    sa.Column('kind', sa.String(length=16), nullable=False),
    sa.Column('trial_id', sa.Integer(), nullable=False),
    sa.Column('other_trial_id', sa.Integer(), nullable=True),
    sa.Column('expires_at', sa.DateTime(timezone=True), nullable=False),
    sa.CheckConstraint("kind IN ('rate', 'compare')", name=op.f('ck_holds_kind')),
    sa.ForeignKeyConstraint(['other_trial_id'], ['trials.id'], name=op.f('fk_holds_other_trial_id_trials')),
    sa.ForeignKeyConstraint(['rater_id'], ['raters.id'], name=op.f('fk_holds_rater_id_raters')),
    sa.ForeignKeyConstraint(['session_id'], ['sessions.id'], name=op.f('fk_holds_session_id_sessions')),
    sa.ForeignKeyConstraint(['trial_id'], ['trials.id'], name=op.f('fk_holds_trial_id_trials')),
    sa.PrimaryKeyConstraint('id', name=op.f('pk_holds'))
    )
    op.create_index(op.f('ix_holds_rater_id'), 'holds', ['rater_id'], unique=False)
    op.create_index(op.f('ix_holds_session_id_expires_at'), 'holds', ['session_id', 'expires_at'], unique=False)
