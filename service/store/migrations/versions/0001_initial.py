"""Initial schema: jobs, results, meshes, robots.

Revision ID: 0001
Revises:
Create Date: 2025-01-01
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _ts(name: str, nullable: bool) -> sa.Column:
    return sa.Column(name, sa.DateTime(timezone=True), nullable=nullable)


def upgrade() -> None:
    op.create_table(
        "jobs",
        sa.Column("id", sa.String(30), nullable=False, comment="job_ + 26-character ULID"),
        sa.Column("tenant", sa.String(255), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("name", sa.Text(), nullable=True),
        sa.Column("robot_id", sa.Text(), nullable=False),
        sa.Column("spec", sa.Text(), nullable=False),
        sa.Column("spec_sha256", sa.String(64), nullable=False),
        sa.Column("idempotency_key", sa.String(255), nullable=True),
        _ts("created_at", False),
        _ts("updated_at", False),
        _ts("started_at", True),
        _ts("finished_at", True),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("worker_id", sa.Text(), nullable=True),
        sa.Column("lease_token", sa.String(64), nullable=True),
        _ts("lease_expires_at", True),
        sa.Column(
            "lease_seconds", sa.Float(), nullable=True, comment="length of the last lease granted"
        ),
        sa.Column("cancel_requested", sa.Boolean(), nullable=False),
        sa.Column("progress_stage", sa.Text(), nullable=True),
        sa.Column("progress_fraction", sa.Float(), nullable=False),
        sa.Column("progress_iteration", sa.Integer(), nullable=False),
        sa.Column("progress_best", sa.Float(), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("feasible", sa.Boolean(), nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_jobs"),
        sa.UniqueConstraint("tenant", "idempotency_key", name="uq_jobs_tenant_idempotency_key"),
        sa.UniqueConstraint("lease_token", name="uq_jobs_lease_token"),
    )
    op.create_index("ix_jobs_tenant_created", "jobs", ["tenant", "created_at", "id"])
    op.create_index(
        "ix_jobs_tenant_status_created", "jobs", ["tenant", "status", "created_at", "id"]
    )
    op.create_index("ix_jobs_status_created", "jobs", ["status", "created_at", "id"])
    op.create_index("ix_jobs_status_lease", "jobs", ["status", "lease_expires_at"])

    op.create_table(
        "results",
        sa.Column("job_id", sa.String(30), nullable=False),
        sa.Column("result", sa.Text(), nullable=False),
        _ts("created_at", False),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name="fk_results_job_id_jobs", ondelete="CASCADE"
        ),
        sa.PrimaryKeyConstraint("job_id", name="pk_results"),
    )

    op.create_table(
        "meshes",
        sa.Column("tenant", sa.String(255), nullable=False),
        sa.Column("id", sa.String(37), nullable=False, comment="mesh_ + sha256[:32]"),
        sa.Column("sha256", sa.String(64), nullable=False),
        sa.Column("format", sa.String(16), nullable=False),
        sa.Column("units", sa.String(16), nullable=False),
        sa.Column("triangles", sa.Integer(), nullable=False),
        sa.Column(
            "bbox", sa.Text(), nullable=False, comment='{"min": [x, y, z], "max": [x, y, z]}'
        ),
        sa.Column("size_bytes", sa.Integer(), nullable=False),
        sa.Column("data", sa.LargeBinary(), nullable=False),
        _ts("created_at", False),
        sa.PrimaryKeyConstraint("tenant", "id", name="pk_meshes"),
    )

    op.create_table(
        "robots",
        sa.Column("tenant", sa.String(255), nullable=False),
        sa.Column("id", sa.String(255), nullable=False),
        sa.Column("name", sa.Text(), nullable=False),
        sa.Column("urdf", sa.Text(), nullable=False),
        sa.Column("base_link", sa.Text(), nullable=False),
        sa.Column("tip_link", sa.Text(), nullable=False),
        sa.Column("summary", sa.Text(), nullable=False),
        sa.Column(
            "document_sha256",
            sa.String(64),
            nullable=False,
            comment="sha256 of the canonical JSON of name, urdf, base_link, tip_link",
        ),
        _ts("created_at", False),
        sa.PrimaryKeyConstraint("tenant", "id", name="pk_robots"),
    )


def downgrade() -> None:
    op.drop_table("robots")
    op.drop_table("meshes")
    op.drop_table("results")
    op.drop_index("ix_jobs_status_lease", table_name="jobs")
    op.drop_index("ix_jobs_status_created", table_name="jobs")
    op.drop_index("ix_jobs_tenant_status_created", table_name="jobs")
    op.drop_index("ix_jobs_tenant_created", table_name="jobs")
    op.drop_table("jobs")
