"""The category table of ontology/categories.ttl, read through dashkb.tbox.ontology."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dashkb.errors import InvalidInputError
from dashkb.perception.io import default_data_dir
from dashkb.tbox import ontology
from dashkb.tbox.ontology import (
    categories,
    categories_path,
    category_from_code,
    dgsm_class_from_code,
    dgsm_index_from_code,
    known_class,
    known_classes,
)

# The COLD codes of cold-graphspn/SOURCE.md.
SOURCE_CODES = {"1PO", "2PO", "MPO", "LO", "PRO", "CR", "DW", "EV", "ST", "AT", "BA", "KT", "MR", "LMR",
                "CF", "LR", "RL", "LAB", "TR", "WS", "PT", "PA", "UN"}


def test_the_ttl_parses_and_has_the_vocabulary():
    import rdflib
    from rdflib.namespace import OWL, RDF, RDFS, SKOS

    path = categories_path()
    assert path == Path(ontology.__file__).resolve().parents[2] / "ontology" / "categories.ttl"
    g = rdflib.Graph().parse(path, format="turtle")
    dash = rdflib.Namespace("https://dashkb.org/ontology#")
    assert ontology.namespace() == str(dash)
    assert (rdflib.URIRef("https://dashkb.org/ontology/categories"), RDF.type, OWL.Ontology) in g
    for name in ("Corridor", "Doorway", "SmallOffice", "LargeOffice"):
        assert (dash[name], RDF.type, OWL.Class) in g
        assert (dash[name], RDFS.subClassOf, dash.PlaceCategory) in g
    rooms = set(g.subjects(RDF.type, dash.RoomCategory))
    assert len(rooms) == len(SOURCE_CODES)
    assert {str(o) for r in rooms for o in g.objects(r, SKOS.notation)} == SOURCE_CODES
    assert all((r, SKOS.inScheme, dash.ColdCategories) in g for r in rooms)


def test_one_category_per_source_code():
    cats = categories()
    assert set(cats) == SOURCE_CODES
    for code, cat in cats.items():
        assert cat.code == code and cat.label and cat.iri.startswith("https://dashkb.org/ontology#")
    assert len({c.iri for c in cats.values()}) == len(cats)
    assert category_from_code("1PO").label == "one-person office"
    assert category_from_code("PRO").label == "professor's office"
    assert category_from_code("KT").label == "kitchen"


def test_mapping_of_notes_md():
    # NOTES.md: CR -> corridor, DW -> doorway, 1PO -> small office, {2PO, MPO, LO, PRO} -> large office;
    # everything else novel
    expected = {"CR": "corridor", "DW": "doorway", "1PO": "small_office",
                "2PO": "large_office", "MPO": "large_office", "LO": "large_office", "PRO": "large_office"}
    for code in SOURCE_CODES:
        assert dgsm_class_from_code(code) == expected.get(code), code
        assert category_from_code(code).is_novel == (code not in expected)
    assert known_class("large_office").codes == ("2PO", "LO", "MPO", "PRO")
    assert known_class("small_office").codes == ("1PO",)
    assert known_class("doorway").iri == "https://dashkb.org/ontology#Doorway"


def test_known_classes_order_is_the_class_index():
    assert known_classes() == ("corridor", "doorway", "small_office", "large_office")
    assert ontology.KNOWN_CLASSES == known_classes()
    assert [known_class(k).index for k in known_classes()] == [0, 1, 2, 3]
    assert [dgsm_index_from_code(c) for c in ("CR", "DW", "1PO", "MPO", "MR")] == [0, 1, 2, 3, None]


def test_unknown_code_lists_the_known_ones():
    with pytest.raises(InvalidInputError) as exc:
        category_from_code("XYZ")
    msg = str(exc.value)
    assert msg.startswith("unknown room category code 'XYZ'; the codes of ontology/categories.ttl are: 1PO, 2PO, AT")
    assert all(code in msg for code in SOURCE_CODES)
    with pytest.raises(InvalidInputError, match="unknown room category code"):
        dgsm_class_from_code("")
    with pytest.raises(InvalidInputError, match="known classes: corridor, doorway, small_office, large_office"):
        known_class("kitchen")
    with pytest.raises(AttributeError):
        ontology.NOT_A_THING  # noqa: B018


def test_table_covers_every_code_in_the_data():
    root = default_data_dir() / "cold-graphspn"
    if not root.is_dir():
        pytest.skip(f"COLD data folder {root} absent")
    seen: set[str] = set()
    for labels in root.glob("groundtruth/*/*/labels.json"):
        seen |= {rid.split("-")[1] for rid in json.loads(labels.read_text())["rooms"]}
    for nodes in root.glob("topomaps/*/*/nodes.dat"):
        seen |= {line.split()[8] for line in nodes.read_text().splitlines() if line.strip()}
    for rooms in root.glob("topomaps/*/*/rooms.dat"):
        seen |= {line.split()[1].split("-")[1] for line in rooms.read_text().splitlines() if line.strip()}
    assert len(seen) >= 17  # the Stockholm files use 17 codes
    missing = seen - set(categories())
    assert not missing, f"codes in the data but not in ontology/categories.ttl: {sorted(missing)}"


def test_parsed_once():
    ontology._table_cached.cache_clear()
    categories()
    category_from_code("CR")
    known_classes()
    info = ontology._table_cached.cache_info()
    assert info.misses == 1 and info.hits >= 2


EXTRA_TTL = """@prefix dash: <https://dashkb.org/ontology#> .
@prefix owl:  <http://www.w3.org/2002/07/owl#> .
@prefix rdfs: <http://www.w3.org/2000/01/rdf-schema#> .
@prefix skos: <http://www.w3.org/2004/02/skos/core#> .
@prefix xsd:  <http://www.w3.org/2001/XMLSchema#> .
dash:Lounge a owl:Class ; rdfs:subClassOf dash:PlaceCategory ; rdfs:label "lounge"@en ;
    dash:classKey "lounge" ; dash:classIndex "4"^^xsd:nonNegativeInteger .
dash:Cat_LNG a dash:RoomCategory ; skos:notation "LNG" ; rdfs:label "staff lounge"@en ; dash:dgsmClass dash:Lounge .
dash:Cat_SRV a dash:RoomCategory ; skos:notation "SRV" ; rdfs:label "server room"@en .
"""


def test_extra_turtle_adds_categories_and_classes(tmp_path):
    extra = tmp_path / "mine.ttl"
    extra.write_text(EXTRA_TTL)
    assert "SRV" not in categories() and known_classes() == ("corridor", "doorway", "small_office", "large_office")
    assert category_from_code("SRV", extra).label == "server room"
    assert ontology.category_from_name("server room", extra).code == "SRV"
    assert ontology.category_from_name("Server_Room", extra).code == "SRV"
    assert known_classes(extra)[-1] == "lounge"
    assert ontology.class_key_from_code("LNG", extra) == "lounge"
    assert ontology.class_key_from_code("SRV", extra) == "server_room"
    assert ontology.class_key_from_code("MR") == "meeting_room"
    with pytest.raises(InvalidInputError, match="--ontology"):
        ontology.category_from_name("server room")
    bad = tmp_path / "bad.ttl"
    bad.write_text("this is not turtle {")
    from dashkb.errors import DataNotFoundError, FileFormatError

    with pytest.raises(FileFormatError, match="bad.ttl"):
        categories(bad)
    with pytest.raises(DataNotFoundError, match="absent.ttl"):
        categories(tmp_path / "absent.ttl")
    clash = tmp_path / "clash.ttl"  # a second class with index 3: the table rules hold on the union
    clash.write_text(EXTRA_TTL.replace('"4"^^', '"3"^^'))
    with pytest.raises(FileFormatError, match="classIndex"):
        known_classes(clash)
