; dashkb room-level domain: the top of the planning hierarchy (dashkb.planning.hierarchy).
;
; A `room` object (named a<id>) is a region of places: a room of the semantic layer, a part of
; one when it is large (split into connected blocks of at most a few hundred places), or a
; connected group of places that belong to no room (a doorway, places with no semantics yet).
; Each placeholder belongs to the region of the place it hangs from. Two regions are joined
; when a path joins places of both; the refinement crosses at the region pair's door (the
; crossing path chosen for them).
;
; Costs (dashkb.planning.costs, the same units as domains/places.pddl), estimated from the
; regions' centres (the place nearest a region's mean position), with the travel term
; RATE * straight-line distance [m], RATE the median path cost per metre of the view's paths
; (at least METRE_COST):
;   (door-cost ?a ?b)      travel centre(a) -> door -> centre(b), plus the door's path cost
;                          (the robot's region is seen from the robot's place);
;   (room-cost ?r ?c)      travel to a place of r + the place-level room-cost of r for c;
;   (place-cost ?r ?c)     min over places n of r of travel + category-cost(n, c);
;   (expect-cost ?r ?c)    min over placeholders n of r of travel + path cost + assume-cost(n, c);
;   (ask-cost ?r ?c)       min over novel places n of r of travel + answer-cost(n, c);
;   (explore-cost ?r)      twice the travel to the farthest placeholder of r (out and back).
(define (domain dash-rooms)
  (:requirements :strips :typing :action-costs)
  (:types room category)
  (:predicates
    (in ?r - room)
    (joined ?a - room ?b - room)
    (room-category ?r - room ?c - category)   ; r is (part of) a semantic room that may be c
    (place-category ?r - room ?c - category)  ; a place of r may be of category c
    (expects ?r - room ?c - category)         ; a placeholder of r is expected to be c
    (has-novel ?r - room)                     ; r holds a novel place
    (novel-answer ?c - category)
    (has-placeholders ?r - room)
    (explored-from ?r - room)
    (asked-in ?r - room)
    (found-place ?c - category)
    (found-room ?c - category))
  (:functions
    (total-cost) - number
    (door-cost ?a - room ?b - room) - number
    (room-cost ?r - room ?c - category) - number
    (place-cost ?r - room ?c - category) - number
    (expect-cost ?r - room ?c - category) - number
    (ask-cost ?r - room ?c - category) - number
    (explore-cost ?r - room) - number)

  (:action go
    :parameters (?from - room ?to - room)
    :precondition (and (in ?from) (joined ?from ?to))
    :effect (and (not (in ?from)) (in ?to)
                 (increase (total-cost) (door-cost ?from ?to))))

  (:action recognise-room
    :parameters (?r - room ?c - category)
    :precondition (and (in ?r) (room-category ?r ?c))
    :effect (and (found-room ?c)
                 (increase (total-cost) (room-cost ?r ?c))))

  (:action recognise-place
    :parameters (?r - room ?c - category)
    :precondition (and (in ?r) (place-category ?r ?c))
    :effect (and (found-place ?c)
                 (increase (total-cost) (place-cost ?r ?c))))

  ; assumptive exploration from a region: a placeholder of r is bet to be of category c
  (:action assume-category
    :parameters (?r - room ?c - category)
    :precondition (and (in ?r) (expects ?r ?c))
    :effect (and (found-place ?c) (found-room ?c)
                 (increase (total-cost) (expect-cost ?r ?c))))

  (:action ask-person
    :parameters (?r - room ?c - category)
    :precondition (and (in ?r) (has-novel ?r) (novel-answer ?c))
    :effect (and (asked-in ?r) (found-place ?c) (found-room ?c)
                 (increase (total-cost) (ask-cost ?r ?c))))

  ; exploring the placeholders of a region (refined by a place-level `explore` problem)
  (:action explore-from
    :parameters (?r - room)
    :precondition (and (in ?r) (has-placeholders ?r))
    :effect (and (explored-from ?r)
                 (increase (total-cost) (explore-cost ?r))))
)
