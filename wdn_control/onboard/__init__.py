"""Onboarding a new network: model diagnosis and a first site configuration."""
