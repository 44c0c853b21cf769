"""Trial leases: who runs a running trial, and until when.

`trials.lease_owner` names the server process that claimed the trial (its host, process id
and a random tag) and `trials.lease_expires_at` when the claim lapses unless renewed
(app.services.leases). Existing rows have no lease: a trial left running by a server before
this revision counts as expired and is requeued at the next start, as before.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18 11:00:00+00:00

"""
from typing import Sequence, Union

from alembic import op
import sqlalchemy as sa


revision: str = '0005'
down_revision: Union[str, Sequence[str], None] = '0004'
branch_labels: Union[str, Sequence[str], None] = None
depends_on: Union[str, Sequence[str], None] = None


def upgrade() -> None:
    """Add lease_owner and lease_expires_at to trials."""
    with op.batch_alter_table('trials') as batch:
        batch.add_column(sa.Column('lease_owner', sa.String(length=200), nullable=True))
        batch.add_column(
            sa.Column('lease_expires_at', sa.DateTime(timezone=True), nullable=True)
        )


def downgrade() -> None:
    """Drop the lease columns; running trials stay running (requeued at the next start)."""
    with op.batch_alter_table('trials') as batch:
        batch.drop_column('lease_expires_at')
        batch.drop_column('lease_owner')
