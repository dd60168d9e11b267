//! The twins step for step against the Python envs' numbers (`sims/tests/data`, made by
//! `sims/tests/make_food_fixture.py`).

mod common;
mod food;
mod prey;
