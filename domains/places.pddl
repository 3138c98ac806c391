; dashkb place-level domain: global navigation, epistemic exploration, semantic goals,
; assumptive exploration and human interaction over the topological and semantic layers.
;
; Objects: every place and placeholder of the topological layer is a `node`; placeholders
; are also `(placeholder ?n)`. Categories are `category` objects, rooms `room` objects.
; Costs: (path-cost ?a ?b) = round(SCALE * -ln p) for a path of navigability p (SCALE = 100
; by default, see dashkb.planning.costs), at least 1 per move; (assume-cost ?n ?c) =
; round(SCALE * -ln P(category c | placeholder n)) from the DGSM's expectation for the
; partial peripersonal grid at the placeholder; (ask-cost) the cost of asking a person.
(define (domain dash-places)
  (:requirements :strips :typing :negative-preconditions :action-costs)
  (:types node category room)
  (:predicates
    (at ?n - node)
    (path ?a - node ?b - node)
    (placeholder ?n - node)
    (explored ?n - node)
    (has-category ?n - node ?c - category)
    (in-room ?n - node ?r - room)
    (room-category ?r - room ?c - category)
    (expected-category ?n - node ?c - category)
    (novel ?n - node)
    (asked ?n - node)
    (found-place ?c - category)
    (found-room ?c - category))
  (:functions
    (total-cost) - number
    (path-cost ?a - node ?b - node) - number
    (assume-cost ?n - node ?c - category) - number
    (ask-cost) - number)

  ; navigation along a path between places
  (:action move
    :parameters (?from - node ?to - node)
    :precondition (and (at ?from) (path ?from ?to) (explored ?to))
    :effect (and (not (at ?from)) (at ?to)
                 (increase (total-cost) (path-cost ?from ?to))))

  ; epistemic exploration: travelling to a placeholder explores it
  (:action explore
    :parameters (?from - node ?to - node)
    :precondition (and (at ?from) (path ?from ?to) (placeholder ?to) (not (explored ?to)))
    :effect (and (not (at ?from)) (at ?to) (explored ?to)
                 (increase (total-cost) (path-cost ?from ?to))))

  ; assumptive exploration: explore a placeholder assuming the category the DGSM expects
  ; there; the plan is a bet, paid for by -log P(category)
  (:action explore-expecting
    :parameters (?from - node ?to - node ?c - category)
    :precondition (and (at ?from) (path ?from ?to) (placeholder ?to) (not (explored ?to))
                       (expected-category ?to ?c))
    :effect (and (not (at ?from)) (at ?to) (explored ?to) (has-category ?to ?c)
                 (increase (total-cost) (path-cost ?from ?to))
                 (increase (total-cost) (assume-cost ?to ?c))))

  ; semantic goals: being at a place of a category, in a room of a category
  (:action recognise-place
    :parameters (?n - node ?c - category)
    :precondition (and (at ?n) (has-category ?n ?c))
    :effect (found-place ?c))

  (:action recognise-room
    :parameters (?n - node ?r - room ?c - category)
    :precondition (and (at ?n) (in-room ?n ?r) (room-category ?r ?c))
    :effect (found-room ?c))

  ; human interaction: at a place of a novel category, ask a person what it is
  (:action ask-person
    :parameters (?n - node)
    :precondition (and (at ?n) (novel ?n))
    :effect (and (asked ?n) (increase (total-cost) (ask-cost))))
)
