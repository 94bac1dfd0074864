"""The synthetic urban driving world: the embedded default data source.

A procedural city (`city_map`), traffic that follows it (`traffic`,
`pedestrians`), a human-like expert ego (`expert`), an AV-grade perception model
(`perception`) and a writer of the Lyft Level 5 zarr layout (`writer`), put
together by `generate.generate_dataset`.
"""
