"""APPL's POMDPX (factored XML; its schema is in ../shared/appl/): `read` (the XML, the
variables, each table's Parameter entries into cells, the joins, the Model) and
`write` (the factored form when the model has one, else the joint)."""
