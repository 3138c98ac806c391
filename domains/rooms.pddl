; dashkb room-level domain: the top of the planning hierarchy. Rooms are groups of places of
; one category between doorways (the semantic layer); two rooms are joined when a path joins
; places of both. (door-cost ?a ?b) = round(SCALE * -ln p) + the distance term of the
; refined place-level moves, see dashkb.planning.costs.
(define (domain dash-rooms)
  (:requirements :strips :typing :action-costs)
  (:types room category)
  (:predicates
    (in ?r - room)
    (joined ?a - room ?b - room)
    (room-category ?r - room ?c - category)
    (unexplored-beyond ?r - room)
    (found-room ?c - category)
    (explored-from ?r - room))
  (:functions
    (total-cost) - number
    (door-cost ?a - room ?b - room) - number)

  (:action go
    :parameters (?from - room ?to - room)
    :precondition (and (in ?from) (joined ?from ?to))
    :effect (and (not (in ?from)) (in ?to)
                 (increase (total-cost) (door-cost ?from ?to))))

  (:action recognise-room
    :parameters (?r - room ?c - category)
    :precondition (and (in ?r) (room-category ?r ?c))
    :effect (found-room ?c))

  ; a room with placeholders leading out of it is where exploration continues
  (:action explore-from
    :parameters (?r - room)
    :precondition (and (in ?r) (unexplored-beyond ?r))
    :effect (explored-from ?r))
)
