"""The Zenoh edge: wire messages, key space, the transport interface, Zenoh and the router.

``messages`` (the wire messages as msgspec Structs, validation on receipt), ``keys`` (the key
space and key-expression matching), ``netconfig`` (how a process joins),
``transport`` (the ``Transport`` interface and its in-memory fake: no zenoh
import), ``zenoh_transport`` (the real one), ``positions`` (the latest position
of every agent heard, for the plume server) and ``router`` (a Zenoh router in
Python). Only ``zenoh_transport`` and ``router`` import zenoh.
"""
